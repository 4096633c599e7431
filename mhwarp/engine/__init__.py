"""The engine: the static Model and time-varying State (model.py), the stable time step
(timestep.py), the solver that launches the kernels (solver.py), the Control of what a
user changes between steps (control.py), read-only observers (observe.py), and the CPU
threads of one run (threads.py)."""
