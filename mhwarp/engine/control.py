"""What a user changes between steps, kept apart from the static Model (newton's Control):
the contact law in force, Cundall's local damping, the time step and the simulated time it
accumulates, wall targets (driven speeds with their ramps, servo stresses) and external
loads. Values that kernels read from device arrays (wall targets, the contact parameters)
keep the captured graphs when they change; a change of a launch argument (dt, Cundall's
alpha) or of which kernel is compiled says so (``Control.kernels_changed``) and the solver
captures anew.
"""

from __future__ import annotations

import copy
import dataclasses
import math
import numbers

import numpy as np
import warp as wp

from ..errors import SceneError, StabilityError
from ..physics.laws import ContactLaw
from .state_dict import StateDictError, device_arrays, load_arrays
from .timestep import critical_time_step

WALL_SPEED, WALL_SERVO = 0, 1


class Control:
    """Control of one simulation on ``model.device``.

    ``contact`` (ContactLaw), ``contact_parameters`` (its kernel array) and
    ``wall_contact_parameters`` (the law at each wall, one row a wall); ``local_damping``
    (Cundall alpha); ``dt`` [s] and ``time_segments`` [(first step, time at it [s], dt)]:
    simulated time is accumulated over changes of dt, so ``time_at(step)`` is exact for
    any step of the run. Walls (W,): ``wall_mode`` (0 driven, 1 servo), ``wall_target_stress``
    [Pa], ``wall_target_velocity`` [m/s] and ``wall_ramp_rate`` [1/s] of a speed ramp
    (progress in State.wall_ramp). ``external_force`` (N, 2) [N/m], ``external_torque`` (N,)
    [N m/m]: allocated only when the scene has external loads.
    """

    def __init__(self, model, scene, dt, critical_dt, critical_reason, allow_unstable=False):
        self.scene = scene  # read only: a new contact law's stable step is taken on it
        self.device = model.device
        self.dtype, self.vec = model.dtype, model.vec
        self.critical_dt, self.critical_reason = critical_dt, critical_reason
        self.contact = scene.contact
        self.contact_parameters = wp.array(np.asarray(self.contact.parameter_values()), dtype=self.dtype,
                                           device=self.device)
        self.wall_contact_parameters = wp.array(np.asarray(self.contact.wall_parameter_values(scene.walls)),
                                                dtype=self.dtype, device=self.device)
        self.local_damping = float(scene.local_damping)
        self.allow_unstable = False
        self.dt = self._checked_dt(dt, allow_unstable)
        self.allow_unstable = bool(allow_unstable) and self.dt > critical_dt  # kept in checkpoints
        self.time_segments = [(0, 0.0, self.dt)]
        self.kernels_changed = True  # read and cleared by the solver
        walls = scene.walls

        def array(values, dtype):
            return wp.array(np.asarray(values), dtype=dtype, device=self.device)

        self.wall_count = model.wall_count
        self.wall_mode = array(np.zeros(0) if walls is None else walls.mode, wp.int32)
        self.wall_target_stress = array(np.zeros(0) if walls is None else walls.target_stress, self.dtype)
        self.wall_target_velocity = array(np.zeros(0) if walls is None else walls.target_velocity, self.dtype)
        self.wall_ramp_rate = array(np.zeros(0) if walls is None else walls.ramp_rate, wp.float64)
        self._wall_mode_host = np.asarray(np.zeros(0) if walls is None else walls.mode, dtype=np.int32).copy()
        self.has_external_load = bool(scene.has_external_load or model.generic)
        loaded = self.has_external_load
        self.external_force = array(scene.external_force if loaded else np.zeros((0, 2)), self.vec)
        self.external_torque = array(scene.external_torque if loaded else np.zeros(0), self.dtype)

    # -- time step and simulated time -------------------------------------------------------
    def _checked_dt(self, dt, allow_unstable):
        dt = float(dt)
        if not dt > 0.0 or not math.isfinite(dt):
            raise StabilityError(f"dt = {dt} s must be a positive number")
        if dt > self.critical_dt and not allow_unstable:
            raise StabilityError(
                f"dt = {dt:.4g} s is {dt / self.critical_dt:.3g} times the critical step "
                f"{self.critical_dt:.4g} s ({self.critical_reason}); use "
                f"dt <= {self.critical_dt:.4g} s, or pass allow_unstable=True to run anyway")
        return dt

    def set_dt(self, dt, step, allow_unstable=False):
        """The time step [s] from ``step`` on; the time reached so far is kept."""
        dt = self._checked_dt(dt, allow_unstable)
        time_now = self.time_at(step)
        first, _, _ = self.time_segments[-1]
        if first == step:
            self.time_segments[-1] = (step, time_now, dt)
        else:
            self.time_segments.append((int(step), time_now, dt))
        self.dt = dt
        self.allow_unstable = self.allow_unstable or dt > self.critical_dt
        self.kernels_changed = True  # dt is a launch argument: recapture

    def time_at(self, step):
        """Simulated time [s] at ``step``."""
        return float(self.times_at(np.array([int(step)]))[0])

    def times_at(self, steps):
        """time_at for an integer array (break steps; -1 entries give NaN)."""
        steps = np.asarray(steps, dtype=np.int64)
        times = np.full(steps.shape, np.nan)
        for first, time_then, dt in self.time_segments:
            mask = steps >= first
            times[mask] = time_then + (steps[mask] - first) * dt
        times[steps < 0] = np.nan
        return times

    # -- contact law and damping ------------------------------------------------------------
    def set_contact(self, contact, allow_unstable=False):
        """A new contact law for the next steps; histories are kept. The same sub-models
        keep the compiled kernel (only their parameters change); others recompile. The
        stable step is taken again for the new law, and a dt above it is refused."""
        if not isinstance(contact, ContactLaw):
            raise TypeError(f"set_contact takes a ContactLaw (e.g. mhwarp.LinearContact(...)), not {contact!r}")
        kinds_changed = contact.kernel_kinds != self.contact.kernel_kinds
        if type(contact.normal) is not type(self.contact.normal):
            raise ValueError(f"set_contact: the normal model {self.contact.normal.model!r} cannot become "
                             f"{contact.normal.model!r} in a run (the walls' stiffness and the servo are the normal "
                             "law's); make a new Simulation (Simulation.scene_now() with the new law)")
        if kinds_changed and contact.history_slots != self.contact.history_slots:
            raise ValueError("a contact law with other history slots needs a new Simulation "
                             "(Simulation.scene_now() and carry_contacts_from())")
        trial = copy.copy(self.scene)
        trial.contact = contact
        critical_dt, reason = critical_time_step(trial)
        if self.dt > critical_dt and not (allow_unstable or self.allow_unstable):
            raise StabilityError(f"dt = {self.dt:.4g} s is above the critical step {critical_dt:.4g} s of the new "
                                 f"contact law ({reason}); lower dt first (set_dt) or pass allow_unstable=True")
        values = np.asarray(contact.parameter_values())
        wall_values = np.asarray(contact.wall_parameter_values(self.scene.walls))
        if len(values) != self.contact_parameters.shape[0]:
            self.contact_parameters = wp.array(values, dtype=self.dtype, device=self.device)
            self.wall_contact_parameters = wp.array(wall_values, dtype=self.dtype, device=self.device)
            kinds_changed = True  # new arrays: the captured graphs hold the old ones
        else:
            self.contact_parameters.assign(wp.array(values, dtype=self.dtype, device=self.device))
            self.wall_contact_parameters.assign(wp.array(wall_values, dtype=self.dtype, device=self.device))
        self.critical_dt, self.critical_reason = critical_dt, reason
        self.contact = contact
        self.kernels_changed = self.kernels_changed or kinds_changed

    def set_friction(self, friction):
        """Coulomb friction of the disk-disk contacts (dataclasses.replace on the law)."""
        friction = float(friction)
        if not (math.isfinite(friction) and friction >= 0.0):
            raise ValueError(f"friction = {friction} must be a number >= 0")
        self.set_contact(dataclasses.replace(
            self.contact, tangential=dataclasses.replace(self.contact.tangential, friction=friction)))

    def set_local_damping(self, alpha):
        """Cundall's local damping alpha (0 turns it off: compiled out)."""
        if isinstance(alpha, bool) or not isinstance(alpha, numbers.Real):
            raise ValueError(f"local damping alpha = {alpha!r} must be a number in [0, 1)")
        alpha = float(alpha)
        if not 0.0 <= alpha < 1.0:
            raise ValueError(f"local damping alpha = {alpha} must lie in [0, 1)")
        # alpha is a launch argument (captured graphs hold it), and 0 compiles the term out
        self.kernels_changed = True
        self.local_damping = alpha

    # -- walls --------------------------------------------------------------------------------
    def check_wall(self, wall):
        if not 0 <= int(wall) < self.wall_count:
            raise IndexError(f"wall {wall} does not exist: the scene has {self.wall_count} walls")
        return int(wall)

    @staticmethod
    def _assign(array, index, value):
        data = array.numpy()
        data[index] = value
        array.assign(wp.array(data, dtype=array.dtype, device=array.device))

    def set_wall_mode(self, wall, mode):
        self._assign(self.wall_mode, wall, mode)
        servo_before = self.has_servo_walls
        self._wall_mode_host[wall] = mode
        if self.has_servo_walls != servo_before:
            self.kernels_changed = True  # the wall forces are then summed every step

    @property
    def has_servo_walls(self):
        return bool(np.any(self._wall_mode_host == WALL_SERVO))

    def set_wall_servo(self, wall, stress):
        wall = self.check_wall(wall)
        stress = float(stress)
        if not math.isfinite(stress):
            raise ValueError(f"servo stress {stress} Pa is not finite")
        self._assign(self.wall_target_stress, wall, stress)
        self.set_wall_mode(wall, WALL_SERVO)

    def set_wall_velocity(self, state, wall, speed, ramp_time=0.0):
        """Drive ``wall`` at ``speed`` [m/s] along its inward normal; with ``ramp_time`` [s]
        > 0 from rest along the smoothstep 3 p^2 - 2 p^3 of p = elapsed / ramp_time."""
        wall = self.check_wall(wall)
        speed, ramp_time = float(speed), float(ramp_time)
        if not math.isfinite(speed):
            raise ValueError(f"wall speed {speed} m/s is not finite")
        if not (math.isfinite(ramp_time) and ramp_time >= 0.0):
            raise ValueError(f"ramp_time = {ramp_time} s must be >= 0")
        ramping = ramp_time > 0.0
        self._assign(state.wall_velocity, wall, 0.0 if ramping else speed)
        self._assign(state.wall_ramp, wall, 0.0 if ramping else 1.0)
        self._assign(self.wall_target_velocity, wall, speed)
        self._assign(self.wall_ramp_rate, wall, 1.0 / ramp_time if ramping else 0.0)
        self.set_wall_mode(wall, WALL_SPEED)

    # -- external loads ------------------------------------------------------------------------
    def set_external_load(self, force=None, torque=None):
        if not self.has_external_load:
            raise ValueError("this scene has no external load compiled in: give "
                             "Scene(external_force=..., external_torque=...) (zeros are fine)")
        n = self.external_force.shape[0]
        for name, value, target, shape in (("external_force", force, self.external_force, (n, 2)),
                                           ("external_torque", torque, self.external_torque, (n,))):
            if value is None:
                continue
            value = np.asarray(value, dtype=np.float64)
            if value.shape != shape or not np.all(np.isfinite(value)):
                raise SceneError(name, f"shape {value.shape}{'' if np.all(np.isfinite(value)) else ', not finite'}",
                                 f"give finite loads of shape {shape} [N/m, N m/m]")
            target.assign(wp.array(value, dtype=target.dtype, device=self.device))

    # -- saving and restoring ------------------------------------------------------------------
    def state_dict(self):
        """Its arrays (numpy copies: wall modes and targets, loads, the contact parameters)
        and host values: the contact law (ContactLaw.to_dict), damping, dt, allow_unstable
        and the record of simulated time."""
        arrays = {name: array.numpy() for name, array in device_arrays(self).items()}
        return dict(arrays, contact=self.contact.to_dict(), local_damping=self.local_damping, dt=self.dt,
                    allow_unstable=self.allow_unstable, time_segments=[list(s) for s in self.time_segments])

    def load_state_dict(self, state, strict=True):
        """Restore ``state`` (a Control.state_dict; ``strict=False``: the entries it holds).
        Another contact law or damping is set as set_contact and set_local_damping set it;
        the contact parameters must be what the law gives (in another precision: the law's
        in this one); the captured kernels are made anew."""
        state = dict(state)
        allow_unstable = bool(state.pop("allow_unstable", self.allow_unstable))
        contact = state.pop("contact", None)
        if contact is not None and contact != self.contact.to_dict():
            # the saved dt is checked against the saved law below, not against the law in force
            self.set_contact(type(self.contact).from_dict(contact), allow_unstable=True)
        if "local_damping" in state and float(state["local_damping"]) != self.local_damping:
            self.set_local_damping(state["local_damping"])
        state.pop("local_damping", None)
        self.dt = self._checked_dt(state.pop("dt", self.dt), allow_unstable or self.allow_unstable)
        self.allow_unstable = allow_unstable or self.allow_unstable
        if "time_segments" in state:
            self.time_segments = self._checked_segments(state.pop("time_segments"))
        elif strict:
            raise StateDictError("time_segments", "is missing")
        if self.time_segments[-1][2] != self.dt:
            raise StateDictError("time_segments", f"end at dt = {self.time_segments[-1][2]!r} s, not the dt in force "
                                 f"{self.dt!r} s")
        # the law's parameter rows, of pairs and of walls, are the law's: checked against it in
        # the same precision, never loaded (files before format 8 have no wall rows)
        for name in ("contact_parameters", "wall_contact_parameters"):
            saved, own = state.pop(name, None), getattr(self, name).numpy()
            if saved is not None:
                saved = np.asarray(saved)
                if saved.dtype == own.dtype and not np.array_equal(saved, own):
                    raise StateDictError(name, "is not what its contact law gives: load it into a Simulation of "
                                         "the scene and law that saved it")
            elif strict and name == "contact_parameters":
                raise StateDictError(name, "is missing: the file is not a whole state dict of a Simulation")
        load_arrays(device_arrays(self, {"contact_parameters", "wall_contact_parameters"}), state, strict)
        self._wall_mode_host = self.wall_mode.numpy().copy()
        self.kernels_changed = True

    @staticmethod
    def _checked_segments(segments):
        """[(first step, time at it [s], dt [s])]: from step 0 at time 0, steps increasing,
        times and steps finite and positive."""
        try:
            segments = [(int(a), float(b), float(c)) for a, b, c in segments]
        except (TypeError, ValueError):
            raise StateDictError("time_segments", f"= {str(segments)[:60]} are not (step, time, dt) triples") from None
        steps = [a for a, _, _ in segments]
        if not segments or segments[0][:2] != (0, 0.0) or any(b <= a for a, b in zip(steps, steps[1:])) or \
                not all(math.isfinite(t) and t >= 0.0 and math.isfinite(dt) and dt > 0.0 for _, t, dt in segments):
            raise StateDictError("time_segments", f"= {str(segments)[:60]} do not start at step 0 and time 0 with "
                                 "increasing steps and positive time steps")
        return segments
