"""The time loop: a flat run of small kernel launches per step, each compiled only for the
terms the scene has, captured once as a graph (a CUDA graph on GPUs, Warp's CPU capture on
the CPU; neighbour-list rebuilds are a conditional branch decided on the device), and
checked by the host once per chunk of steps for list overflow and non-finite state.
"""

from __future__ import annotations

import dataclasses
import math
import sys
import time as _time
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import warp as wp

from .errors import NonFiniteStateError, StabilityError
from .errors import SceneError
from .kernels import (STATUS_BAD_INDEX, STATUS_BAD_STEP, STATUS_CELL_MAX, STATUS_DEEP_OVERLAP,
                      STATUS_MAX_COUNT, STATUS_OVERFLOW, STATUS_REBUILDS, STATUS_STEP)
from .kernels.bonds import make_bond_kernels
from .kernels.broadphase import make_broadphase
from .kernels.forces import make_particle_forces
from .kernels.integrate import make_fused_step, make_integrator
from .kernels.reduce import make_column_sum
from .kernels.walls import make_wall_kernels
from .model import INT_MAX, Model
from .timestep import critical_time_step



def resolve_device(device):
    """The Warp device named ``device``, or a ValueError that lists the available ones."""
    try:
        return wp.get_device(device)
    except (ValueError, RuntimeError):
        available = ", ".join(str(d) for d in wp.get_devices())
        raise ValueError(f"device {device!r} is not available here (available: {available}); "
                         f"use one of those, e.g. --device cpu") from None


def _divisor_at_most(number, limit):
    """Largest divisor of ``number`` not above ``limit``."""
    return max(d for d in range(1, min(number, limit) + 1) if number % d == 0)


def _version():
    from . import __version__
    return __version__


def _scene_parameters(scene):
    """The resolved scene as plain values for the results file."""
    c = scene.contact
    params = {"particle_count": scene.count, "precision": scene.precision,
              "radius_min": float(scene.radius.min()), "radius_max": float(scene.radius.max()),
              "density": float(np.mean(scene.density)), "contact_normal_stiffness": c.normal_stiffness,
              "contact_shear_stiffness": c.shear_stiffness, "contact_friction": c.friction,
              "contact_damping_ratio": c.damping_ratio, "local_damping": scene.local_damping,
              "gravity": scene.gravity.tolist()}
    if scene.walls is not None:
        params["wall_count"] = scene.walls.count
        params["wall_stiffness"] = scene.walls.stiffness.tolist()
    if scene.bonds is not None:
        b = scene.bonds
        params.update(bond_count=len(b.pairs), bond_beta=b.beta, bond_thickness=str(b.thickness),
                      bond_rolling_length=b.rolling_length, bond_calibration=b.calibration.name,
                      hydrate_pore_pressure=b.hydrate.pore_pressure, hydrate_temperature=b.hydrate.temperature,
                      hydrate_density=b.hydrate.density, hydrate_young_modulus=b.hydrate.young_modulus,
                      hydrate_compressive_strength=b.hydrate.compressive_strength,
                      hydrate_tensile_strength=b.hydrate.tensile_strength)
    return params


class Simulation:
    """Run a scene on a device.

    dt: time step [s] (default 0.5 of the critical step, mhwarp.timestep); device: 'cpu' or 'cuda:0';
    skin: neighbour-list skin [m] (default 0.25 mean radius); rebuild: 'skin' (rebuild
    when a disk moved more than skin/2) or 'always'; allow_unstable: accept dt above the
    critical step; graph_steps: steps per CUDA graph replay and per host check;
    specialize: False compiles every optional term in (to measure what specialisation saves);
    neighbor_capacity, cell_capacity: initial slots per disk and per hashed cell (both
    grow on overflow, nothing is dropped);
    max_initial_overlap: refuse a scene whose disks overlap by more than this fraction of
    the smaller radius (coincident disks included); None accepts any overlap.
    Outputs (see mhwarp.output): output_dir, output_every (steps between VTK frames and
    records in run.h5), vtk_format ('pvd' or 'vtkhdf'), checkpoint_every (steps between
    atomic checkpoints output_dir/checkpoint.h5); seed and parameters go to the results.
    """

    def __init__(self, scene, dt=None, device="cpu", skin=None, rebuild="skin", allow_unstable=False,
                 graph_steps=50, neighbor_capacity=12, cell_capacity=8, use_graph=True, max_initial_overlap=0.5,
                 specialize=True,
                 output_dir=None, output_every=None,
                 vtk_format="pvd", checkpoint_every=None, seed=None, parameters=None, _resume=False):
        self.scene = scene
        self.device = resolve_device(device)
        self.critical_dt, self.critical_dt_reason = critical_time_step(scene)
        if dt is None:
            dt = 0.5 * self.critical_dt
        dt = float(dt)
        if not dt > 0.0 or not math.isfinite(dt):
            raise StabilityError(f"dt = {dt} s must be a positive number")
        if dt > self.critical_dt and not allow_unstable:
            raise StabilityError(
                f"dt = {dt:.4g} s is {dt / self.critical_dt:.3g} times the critical step "
                f"{self.critical_dt:.4g} s ({self.critical_dt_reason}); use "
                f"dt <= {self.critical_dt:.4g} s, or pass allow_unstable=True to run anyway")
        self.dt = dt
        self.allow_unstable = bool(allow_unstable) and dt > self.critical_dt  # kept in checkpoints
        if rebuild not in ("skin", "always"):
            raise ValueError(f"rebuild = {rebuild!r}: use 'skin' or 'always'")
        self.rebuild_policy = rebuild
        self.skin = float(0.25 * np.mean(scene.radius) if skin is None else skin)
        if not self.skin > 0.0:
            raise ValueError(f"skin = {self.skin} m must be positive")
        self.output_dir = None if output_dir is None else Path(output_dir)
        self.output_every = None if output_every is None else int(output_every)
        self.checkpoint_every = None if checkpoint_every is None else int(checkpoint_every)
        intervals = [v for v in (self.output_every, self.checkpoint_every) if v]
        if any(v <= 0 for v in intervals):
            raise ValueError("output_every and checkpoint_every must be positive step counts")
        if intervals and self.output_dir is None:
            raise ValueError("output_every/checkpoint_every need an output_dir")
        if self.output_dir is not None and self.output_every is None:
            self.output_every = 1000
            intervals.append(1000)
        self.graph_steps = _divisor_at_most(math.gcd(*intervals), int(graph_steps)) if intervals else int(graph_steps)
        self.seed = seed
        self.parameters = dict(parameters or {})
        self.checkpoint_extra = {}  # caller data stored with each checkpoint
        self.vtk_format = vtk_format

        self.model = Model(scene, self.device, generic=not specialize)
        self.state_data = self.model.state(scene, int(neighbor_capacity))
        m, s = self.model, self.state_data
        dtype, pdtype = m.dtype, m.pdtype
        self._dtype = dtype
        self._pdtype = pdtype
        self._gravity = m.vec(*scene.gravity)
        self._has_gravity = bool(np.any(scene.gravity != 0.0))
        (self._k_begin, self._k_save, self._k_clear_cells, self._k_bin, self._k_build,
         self._k_grow) = make_broadphase(dtype, m.bond_count > 0 or m.generic, pdtype)
        self.local_damping = scene.local_damping
        self._servo_walls = bool(m.wall_count and np.any(m.wall_mode.numpy() == 1))
        self._select_force_kernel()
        self._k_kick_drift, self._k_kick = make_integrator(dtype, self._has_gravity, pdtype)
        self._k_fused = make_fused_step(dtype, self._has_gravity, pdtype)
        self._k_end_step = make_wall_kernels(dtype, pdtype)[0]
        self._k_column_sum = make_column_sum(dtype)
        self._k_bonds = make_bond_kernels(dtype, pdtype) if m.bond_count else None

        n = m.particle_count
        # about two disks per hashed cell on average; the cell side is the largest cutoff
        self.grid_dim = int(min(8192, max(16, 2 ** math.ceil(math.log2(math.sqrt(n / 2) + 1)))))
        # (a hair over the largest cutoff, so rounded cell coordinates never miss a pair)
        self._cell = pdtype(float(2.0 * np.max(scene.radius) + self.skin) * (1.0 + 1e-4))
        s.allocate_cells(m, self.grid_dim, int(cell_capacity))
        self._graph = None
        # CUDA graphs on GPUs; Warp's CPU capture (APIC) replays the same step loop without
        # Python launch overhead on the CPU
        self._use_graph = bool(use_graph)
        self.step_count = 0
        self.max_initial_overlap = max_initial_overlap
        self._prime()
        self._check_initial_overlaps()
        self._vtk = self._results = None
        if self.output_dir is not None:
            self._open_outputs(resume=_resume)

    @property
    def settings(self):
        """Run settings, as a checkpoint stores them."""
        return {"dt": self.dt, "allow_unstable": self.allow_unstable, "device": str(self.device), "skin": self.skin,
                "rebuild": self.rebuild_policy,
                "graph_steps": self.graph_steps, "cell_capacity": self.state_data.cell_capacity,
                "output_dir": None if self.output_dir is None else str(self.output_dir),
                "output_every": self.output_every, "checkpoint_every": self.checkpoint_every,
                "vtk_format": self.vtk_format, "seed": self.seed, "parameters": self.parameters}

    # -- outputs ----------------------------------------------------------------------------
    def _open_outputs(self, resume):
        from .output import Results, VTKSeries

        self.output_dir.mkdir(parents=True, exist_ok=True)
        self._vtk = VTKSeries(self.output_dir, self.vtk_format, resume=resume)
        provenance = {"mhwarp": _version(), "warp": wp.config.version, "numpy": np.__version__,
                      "device": str(self.device), "device_name": self.device.name, "seed": self.seed}
        parameters = dict(self.parameters, **_scene_parameters(self.scene), dt=self.dt,
                          critical_dt=self.critical_dt, skin=self.skin, rebuild=self.rebuild_policy)
        self._results = Results(self.output_dir / "run.h5", parameters, provenance, resume=resume)
        if not resume:
            self._write_output()

    def _write_output(self):
        state, bonds = self.state(), self.bond_state()
        if self._vtk is not None:
            self._vtk.write(self.step_count, self.time, state, self.scene.radius, bonds)
        r = self._results
        if r is not None:
            step, t = self.step_count, self.time
            walls = self.wall_state()
            r.record("kinetic_energy", step, t, self.kinetic_energy(), "J/m")
            if len(walls.force):
                r.record("wall_force", step, t, walls.force, "N/m")
                r.record("wall_position", step, t, walls.position, "m")
            if len(bonds.pairs):
                r.record("intact_bonds", step, t, np.count_nonzero(bonds.intact), "1")
                r.record("broken_bonds_by_mode", step, t,
                         [np.count_nonzero(bonds.break_mode == k) for k in (1, 2, 3, 4)],
                         "1 (tension, compression, shear, rolling)")
                r.set_breaks(bonds)
            r.flush()

    def save_checkpoint(self, path=None, extra=None):
        """Write the full state atomically to ``path`` (default output_dir/checkpoint.h5)."""
        from . import checkpoint

        if path is None:
            if self.output_dir is None:
                raise ValueError("save_checkpoint needs a path or an output_dir")
            path = self.output_dir / "checkpoint.h5"
        return checkpoint.save(self, path, extra=dict(self.checkpoint_extra, **(extra or {})))

    @classmethod
    def from_checkpoint(cls, path, device=None, precision=None):
        """Restore a Simulation from a checkpoint; its outputs continue in the same folder.
        ``precision``: continue in another precision (the state is converted)."""
        from . import checkpoint

        sim, extra = checkpoint.load(path, device=device, precision=precision)
        sim.checkpoint_extra = extra
        return sim

    def close(self, status="complete"):
        """Flush the results file with its final status."""
        if self._results is not None:
            self._results.flush(status=status)

    def _select_force_kernel(self):
        m, scene = self.model, self.scene
        g = m.generic
        parallel = scene.bonds is None or scene.bonds.formation == "parallel"
        self._k_forces = make_particle_forces(
            m.dtype, m.wall_count > 0, m.has_wall_friction, m.bond_count > 0 or g,
            scene.contact.damping_ratio > 0.0 or g, self.local_damping > 0.0 or g, scene.has_external_load or g,
            half_pairs=self.device.is_cpu, pdtype=m.pdtype, bond_parallel=parallel)
        self.features = {"precision": scene.precision, "walls": m.wall_count > 0,
                         "wall_friction": m.has_wall_friction, "bonds": m.bond_count > 0 or g,
                "bond_formation": scene.bonds.formation if m.bond_count else None,
                         "viscous_damping": scene.contact.damping_ratio > 0.0 or g,
                         "local_damping": self.local_damping > 0.0 or g, "gravity": self._has_gravity,
                         "external_load": scene.has_external_load or g}
        self._graph = None

    # -- changing the run between stages ---------------------------------------------------
    def set_local_damping(self, alpha):
        """Cundall's local damping alpha for the next steps (0 turns it off, compiled out)."""
        if not 0.0 <= float(alpha) < 1.0:
            raise ValueError(f"local damping alpha = {alpha} must lie in [0, 1)")
        self.local_damping = float(alpha)
        self._select_force_kernel()

    def set_friction(self, friction):
        """Coulomb friction coefficient of the disk-disk contacts for the next steps (the
        tangential history is kept; a contact above the new cap slips at its next step)."""
        self.scene.contact = dataclasses.replace(self.scene.contact, friction=float(friction))
        self._graph = None

    def set_dt(self, dt, allow_unstable=False):
        """Change the time step [s] (checked against the critical step like at creation)."""
        dt = float(dt)
        if not dt > 0.0 or (dt > self.critical_dt and not allow_unstable):
            raise StabilityError(f"dt = {dt:.4g} s must be positive and at most the critical step "
                                 f"{self.critical_dt:.4g} s ({self.critical_dt_reason})")
        self.dt = dt
        self.allow_unstable = self.allow_unstable or dt > self.critical_dt
        self._graph = None

    def _check_wall(self, wall):
        if not 0 <= int(wall) < self.model.wall_count:
            raise IndexError(f"wall {wall} does not exist: the scene has {self.model.wall_count} walls")
        return int(wall)

    def _set_wall_arrays(self, wall, mode, velocity=None, stress=None, target_velocity=None, ramp=None,
                         ramp_rate=None):
        m, s = self.model, self.state_data
        for array, value in ((m.wall_mode, mode), (s.wall_velocity, velocity), (m.wall_target_stress, stress),
                             (s.wall_target_velocity, target_velocity), (s.wall_ramp, ramp),
                             (s.wall_ramp_rate, ramp_rate)):
            if value is not None:
                data = array.numpy()
                data[wall] = value
                array.assign(wp.array(data, dtype=array.dtype, device=self.device))
        self._refresh_wall_modes()

    def _refresh_wall_modes(self):
        """Whether some wall is servo-controlled (its force is then summed every step)."""
        m = self.model
        servo = bool(m.wall_count and np.any(m.wall_mode.numpy() == 1))
        if servo != self._servo_walls:
            self._servo_walls = servo
            self._graph = None

    def set_wall_velocity(self, wall, speed, ramp_time=0.0):
        """Drive ``wall`` at ``speed`` [m/s] along its inward normal from now on; with
        ``ramp_time`` [s] > 0 the wall starts from rest and reaches the speed along a
        smoothstep 3 p^2 - 2 p^3 of p = elapsed / ramp_time (travelling half of
        speed * ramp_time meanwhile)."""
        speed, ramp_time = float(speed), float(ramp_time)
        if not math.isfinite(speed):
            raise ValueError(f"wall speed {speed} m/s is not finite")
        if not (math.isfinite(ramp_time) and ramp_time >= 0.0):
            raise ValueError(f"ramp_time = {ramp_time} s must be >= 0")
        if ramp_time > 0.0:
            self._set_wall_arrays(self._check_wall(wall), 0, velocity=0.0, target_velocity=speed, ramp=0.0,
                                  ramp_rate=1.0 / ramp_time)
        else:
            self._set_wall_arrays(self._check_wall(wall), 0, velocity=speed, target_velocity=speed, ramp=1.0,
                                  ramp_rate=0.0)

    def set_wall_servo(self, wall, stress):
        """Servo ``wall`` toward the compressive ``stress`` [Pa] from now on."""
        self._set_wall_arrays(self._check_wall(wall), 1, stress=float(stress))

    def scene_now(self, bonds=None):
        """A Scene of the current disk and wall state (for a following stage), with ``bonds``."""
        from .scene import Scene, Walls

        st, old = self.state(), self.scene
        scene = Scene(position=st.position, radius=old.radius, density=old.density, velocity=st.velocity,
                      angular_velocity=st.angular_velocity, angle=st.angle, precision=old.precision,
                      gravity=tuple(old.gravity), local_damping=self.local_damping,
                      external_force=old.external_force if old.has_external_load else None,
                      external_torque=old.external_torque if old.has_external_load else None)
        scene.contact = old.contact
        if old.walls is not None:
            walls = Walls(normal=old.walls.normal, position=self.wall_state().position,
                          stiffness=old.walls.stiffness, friction=old.walls.friction)
            walls.length_walls = old.walls.length_walls.copy()
            walls.fixed_length = old.walls.fixed_length.copy()
            walls.mode = self.model.wall_mode.numpy().copy()
            walls.target_stress = self.model.wall_target_stress.numpy().astype(np.float64)
            walls.velocity = self.wall_state().velocity
            s = self.state_data
            walls.target_velocity = s.wall_target_velocity.numpy().astype(np.float64)
            walls.ramp = s.wall_ramp.numpy().astype(np.float64)
            walls.ramp_rate = s.wall_ramp_rate.numpy().astype(np.float64)
            walls.servo_relaxation, walls.servo_max_speed = old.walls.servo_relaxation, old.walls.servo_max_speed
            scene.walls = walls
        scene.bonds = bonds
        return scene

    def carry_contacts_from(self, other):
        """Take over the neighbour list and tangential histories of ``other`` (same disks), then
        rebuild, so that a following stage continues every unbonded contact exactly."""
        s, o = self.state_data, other.state_data
        if o.capacity > s.capacity:
            s.allocate_neighbors(self.model, o.capacity)
        self._launch(self._k_grow, (self.model.particle_count, o.capacity),
                     [o.capacity, s.capacity, o.neighbor_index, o.neighbor_shear, s.previous_index,
                      s.previous_shear])
        wp.copy(s.previous_count, o.neighbor_count)
        self._launch(self._k_begin, 1, [s.status, s.rebuild_flag])
        self._build_list()
        self._build_until_fits()
        wp.copy(s.force, o.force)
        wp.copy(s.torque, o.torque)
        self._graph = None

    # -- launches ---------------------------------------------------------------------------
    def _launch(self, kernel, dim, inputs):
        wp.launch(kernel, dim=dim, inputs=inputs, device=self.device)

    def _rebuild(self):
        m, s = self.model, self.state_data
        self._launch(self._k_begin, 1, [s.status, s.rebuild_flag])
        self._launch(self._k_save, m.particle_count, [
            s.status, s.capacity, s.neighbor_index, s.neighbor_count, s.neighbor_shear,
            s.previous_index, s.previous_count, s.previous_shear])
        self._build_list()

    def _build_list(self):
        """Bin the disks and build the rows from the saved previous list."""
        m, s = self.model, self.state_data
        self._launch(self._k_clear_cells, s.grid_dim * s.grid_dim, [s.status, s.cell_count])
        self._launch(self._k_bin, m.particle_count, [
            s.status, s.position, self._cell, s.grid_dim, s.cell_capacity, s.cell_count, s.cell_particles])
        self._launch(self._k_build, m.particle_count, [
            s.status, s.capacity, s.position, m.radius, self._dtype(self.skin),
            self._dtype(1e30 if self.max_initial_overlap is None else self.max_initial_overlap),
            self._cell, s.grid_dim,
            s.cell_capacity, s.cell_count, s.cell_particles, s.previous_index, s.previous_count,
            s.previous_shear, m.bond_offset, m.bond_partner, m.bond_id, s.neighbor_index,
            s.neighbor_count, s.neighbor_shear, s.neighbor_bond, s.position_at_build])

    def _forces(self, dt):
        m, s = self.model, self.state_data
        dtype = self._dtype
        c = self.scene.contact
        if m.bond_count:
            self._launch(self._k_bonds, m.bond_count, [
                s.status, dtype(dt), s.position, s.velocity, s.angular_velocity, m.radius,
                m.bond_a, m.bond_b, m.bond_rest_length, m.bond_normal_stiffness, m.bond_shear_stiffness,
                m.bond_rolling_stiffness, m.bond_tensile_strength, m.bond_compressive_strength,
                m.bond_shear_coefficient, m.bond_shear_exponent, m.bond_rolling_coefficient,
                m.bond_rolling_exponent, s.bond_intact, s.bond_normal_force, s.bond_shear_force,
                s.bond_moment, s.bond_force, s.bond_break_step, s.bond_break_time,
                s.bond_break_position, s.bond_break_mode])
        self._launch(self._k_forces, m.particle_count, [
            s.status, s.capacity, dtype(dt), s.position, s.velocity, s.angular_velocity, m.radius, m.mass,
            dtype(c.normal_stiffness), dtype(c.shear_stiffness), dtype(c.friction), dtype(c.damping_ratio),
            dtype(self.local_damping), s.neighbor_index, s.neighbor_count, s.neighbor_shear,
            s.neighbor_bond, m.wall_count, m.wall_normal, s.wall_position, m.wall_stiffness,
            m.wall_friction, s.wall_shear, s.wall_particle_force, m.bond_offset, m.bond_id, m.bond_a,
            s.bond_intact, s.bond_force, s.bond_shear_force, s.bond_moment, s.external_force,
            s.external_torque, s.reaction_force, s.reaction_torque, s.force, s.torque])
        if self._servo_walls:
            # a servo needs its wall force every step; otherwise it is summed when asked for
            self._sum_wall_forces()

    def _sum_wall_forces(self):
        """wall_force[w] and wall_contacts[w] from the per-disk wall forces, level by level."""
        m, s = self.model, self.state_data
        w = m.wall_count
        values, counts, length = s.wall_particle_force, s.wall_contacts, m.particle_count
        row_stride, column_stride, first = 1, m.particle_count, 1
        outputs = s.wall_levels + [(s.wall_force, s.wall_contacts)]
        for out_values, out_counts in outputs:
            out_length = out_values.shape[0] // w
            self._launch(self._k_column_sum, (w, out_length), [
                s.status, s.reduction_group, length, row_stride, column_stride, first, values, counts, out_length,
                out_values, out_counts])
            values, counts, length = out_values, out_counts, out_length
            row_stride, column_stride, first = 1, out_length, 0

    def _wall_inputs(self):
        m, s = self.model, self.state_data
        dtype = self._dtype
        return [m.wall_count, m.wall_mode, m.wall_target_stress, m.wall_length_walls, m.wall_fixed_length,
                m.wall_stiffness, dtype(m.servo_relaxation), dtype(m.servo_max_speed), s.wall_force,
                s.wall_contacts, s.wall_position, s.wall_velocity, s.wall_target_velocity, s.wall_ramp,
                s.wall_ramp_rate]

    def _kick_drift_inputs(self):
        m, s = self.model, self.state_data
        dtype = self._dtype
        half_skin = -1.0 if self.rebuild_policy == "always" else 0.5 * self.skin
        return [s.status, s.rebuild_flag, dtype(self.dt), self._gravity, dtype(half_skin), m.inverse_mass,
                m.inverse_inertia, s.force, s.torque, s.position, s.velocity, s.angle, s.angular_velocity,
                s.position_at_build]

    def _finish_step(self):
        m, s = self.model, self.state_data
        self._forces(self.dt)
        self._launch(self._k_kick, m.particle_count, [
            s.status, self._dtype(self.dt), self._gravity, m.inverse_mass, m.inverse_inertia,
            s.force, s.torque, s.position, s.velocity, s.angular_velocity])
        self._launch(self._k_end_step, 1, [s.status, self._dtype(self.dt)] + self._wall_inputs())

    def _step(self):
        self._launch(self._k_kick_drift, self.model.particle_count, self._kick_drift_inputs())
        wp.capture_if(self.state_data.rebuild_flag, on_true=self._rebuild)
        self._finish_step()

    def _steps(self, count):
        """``count`` steps as one sequence of launches (to capture): between two force
        evaluations one fused kernel ends a step and starts the next."""
        n = self.model.particle_count
        self._launch(self._k_kick_drift, n, self._kick_drift_inputs())
        for k in range(count):
            wp.capture_if(self.state_data.rebuild_flag, on_true=self._rebuild)
            if k == count - 1:
                self._finish_step()
            else:
                self._forces(self.dt)
                self._launch(self._k_fused, n, self._kick_drift_inputs() + self._wall_inputs())

    # -- host control -----------------------------------------------------------------------
    def _status(self):
        return self.state_data.status.numpy()

    def _grow(self, status):
        """Grow the cells and/or neighbour rows that overflowed, keeping the list saved
        before the build, and clear the overflow."""
        m, s = self.model, self.state_data
        if status[STATUS_CELL_MAX] > s.cell_capacity:
            needed = int(status[STATUS_CELL_MAX])
            s.allocate_cells(m, s.grid_dim, needed + max(4, needed // 4))
        elif status[STATUS_MAX_COUNT] > s.capacity:
            needed = int(status[STATUS_MAX_COUNT])
            old_capacity, old_index, old_shear = s.capacity, s.previous_index, s.previous_shear
            s.allocate_neighbors(m, needed + max(4, needed // 4))
            self._launch(self._k_grow, (m.particle_count, old_capacity),
                         [old_capacity, s.capacity, old_index, old_shear, s.previous_index, s.previous_shear])
        status[STATUS_OVERFLOW] = 0
        status[STATUS_MAX_COUNT] = 0
        status[STATUS_CELL_MAX] = 0
        s.status.assign(status)
        self._graph = None

    def _build_until_fits(self):
        """Redo the build from the saved list, growing arrays until everything fits."""
        while True:
            status = self._status()
            if not status[STATUS_OVERFLOW]:
                return
            self._grow(status)
            self._build_list()

    def _prime(self):
        """Build the list and evaluate forces at the current state (no history increment)."""
        self._rebuild()
        self._build_until_fits()
        self._forces(0.0)

    def _check_initial_overlaps(self):
        status = self._status()
        bad = int(status[STATUS_DEEP_OVERLAP])
        if bad != INT_MAX:
            x, r = self.scene.position, self.scene.radius
            d = np.linalg.norm(x - x[bad], axis=1)
            d[bad] = np.inf
            j = int(np.argmin(d - r - r[bad]))
            raise SceneError(
                "position", f"disks {min(bad, j)} and {max(bad, j)} overlap by {r[bad] + r[j] - d[j]:.4g} m, more "
                f"than {self.max_initial_overlap} of the smaller radius ({min(r[bad], r[j]):.4g} m)",
                "separate the disks (check units: metres) or pass max_initial_overlap=None to accept it")
        # from here on deep overlaps (impacts) are the physics', not the input's
        self.max_initial_overlap = None

    def _replay(self, chunk):
        """Run ``chunk`` steps as one captured graph (captured once per chunk length; a
        change of kernels, dt or arrays drops them all)."""
        if self._graph is None:
            self._graph = {}
        graph = self._graph.get(chunk)
        if graph is None:
            with wp.ScopedCapture(device=self.device, force_module_load=True) as capture:
                self._steps(chunk)
            graph = self._graph[chunk] = capture.graph
        wp.capture_launch(graph)

    def run(self, steps, progress=None):
        """Advance ``steps`` steps. ``progress``: None (a bar on stderr for long runs),
        True or False."""
        steps = int(steps)
        if steps < 0:
            raise ValueError(f"steps = {steps} must be >= 0")
        show = progress if progress is not None else steps >= 20 * self.graph_steps and sys.stderr.isatty()
        target = self.step_count + steps
        self.checkpoint_extra["target_step"] = target  # `mhwarp resume` finishes this run
        started = _time.perf_counter()
        while self.step_count < target:
            chunk = min(target - self.step_count, self.graph_steps)
            for interval in (self.output_every, self.checkpoint_every):
                if interval:
                    chunk = min(chunk, interval - self.step_count % interval)
            if self._use_graph and chunk > 1:
                self._replay(chunk)
            else:
                self._step()
            status = self._status()
            if status[STATUS_OVERFLOW]:
                # the step that overflowed was stopped after its drift: finish it
                self._build_until_fits()
                self._finish_step()
                status = self._status()
            self.step_count = int(status[STATUS_STEP])
            if status[STATUS_BAD_STEP] != INT_MAX:
                error = NonFiniteStateError(int(status[STATUS_BAD_STEP]), int(status[STATUS_BAD_INDEX]),
                                            status[STATUS_BAD_STEP] * self.dt)
                if self._results is not None:
                    self._results.flush(status=f"failed: {error}")
                raise error
            if self.output_every and self.step_count % self.output_every == 0:
                self._write_output()
            if self.checkpoint_every and self.step_count % self.checkpoint_every == 0:
                self.save_checkpoint()
            if show:
                done = steps - (target - self.step_count)
                rate = done / max(_time.perf_counter() - started, 1e-9)
                sys.stderr.write(f"\r  step {done}/{steps}  {rate:,.0f} steps/s")
                if self.step_count >= target:
                    sys.stderr.write("\n")
        return self

    # -- inspection -------------------------------------------------------------------------
    @property
    def time(self) -> float:
        """Simulated time [s]."""
        return self.step_count * self.dt

    @property
    def rebuild_count(self) -> int:
        return int(self._status()[STATUS_REBUILDS])

    @property
    def neighbor_capacity(self) -> int:
        return self.state_data.capacity

    def state(self):
        """Numpy copies of the disk state: position (N,2) [m], velocity (N,2) [m/s], angle (N,)
        [rad], angular_velocity (N,) [rad/s], force (N,2) [N/m], torque (N,) [N m/m]."""
        s = self.state_data
        return SimpleNamespace(position=s.position.numpy().astype(np.float64),
                               velocity=s.velocity.numpy().astype(np.float64),
                               angle=s.angle.numpy().astype(np.float64),
                               angular_velocity=s.angular_velocity.numpy().astype(np.float64),
                               force=s.force.numpy().astype(np.float64),
                               torque=s.torque.numpy().astype(np.float64))

    def set_state(self, position=None, velocity=None, angular_velocity=None):
        """Overwrite part of the disk state (numpy arrays), then rebuild and re-evaluate forces."""
        s = self.state_data
        for name, value in (("position", position), ("velocity", velocity),
                            ("angular_velocity", angular_velocity)):
            if value is not None:
                getattr(s, name).assign(wp.array(np.asarray(value), dtype=getattr(s, name).dtype,
                                                 device=self.device))
        self._prime()

    def set_external_load(self, force=None, torque=None):
        """Change the constant external loads: force (N, 2) [N/m], torque (N,) [N m/m]. The
        scene must have been built with an external load (Scene(external_force=...))."""
        s = self.state_data
        if not self.features["external_load"]:
            raise ValueError("this scene has no external load compiled in: give "
                             "Scene(external_force=..., external_torque=...) (zeros are fine)")
        if force is not None:
            s.external_force.assign(wp.array(np.asarray(force), dtype=self.model.vec, device=self.device))
        if torque is not None:
            s.external_torque.assign(wp.array(np.asarray(torque), dtype=self._dtype, device=self.device))

    def kinetic_energy(self) -> float:
        """Translational plus rotational kinetic energy [J/m] (float64 on the host)."""
        st = self.state()
        mass, inertia = self.scene.mass, self.scene.inertia
        return float(0.5 * np.sum(mass * np.sum(st.velocity**2, axis=1))
                     + 0.5 * np.sum(inertia * st.angular_velocity**2))

    def potential_energy(self) -> float:
        """Elastic energy [J/m] in unbonded contacts (1/2 K'_n u_n^2 + 1/2 F_s^2 / K'_s) and
        walls (1/2 k u^2), float64 on the host. Bonds: see bond_energy()."""
        c = self.scene.contact
        contacts = self.contact_state()
        energy = 0.5 * np.sum(contacts.normal_force**2) / c.normal_stiffness
        if c.shear_stiffness > 0:
            energy += 0.5 * np.sum(contacts.shear_force**2) / c.shear_stiffness
        walls = self.scene.walls
        if walls is not None:
            x = self.state().position
            gap = x @ walls.normal.T - self.wall_state().position[None, :]
            overlap = np.maximum(self.scene.radius[:, None] - gap, 0.0)
            energy += 0.5 * np.sum(walls.stiffness[None, :] * overlap**2)
        return float(energy)

    def bond_energy(self) -> float:
        """Elastic energy [J/m] of the intact bonds: 1/2 (F_n^2/K_n + F_s^2/K_s + M^2/K_m)."""
        if not self.model.bond_count:
            return 0.0
        b, p = self.bond_state(), self.model.bond_properties
        e = (b.normal_force**2 / p.normal_stiffness + b.shear_force**2 / p.shear_stiffness
             + b.moment**2 / p.rolling_stiffness)
        return float(0.5 * np.sum(e[b.intact]))

    def rebuild_neighbors(self):
        """Rebuild the neighbour list now (tangential histories carried over)."""
        self._rebuild()
        self._build_until_fits()

    def neighbor_pairs(self):
        """Set of pairs (i < j) in the current neighbour list."""
        s = self.state_data
        index = s.neighbor_index.numpy().reshape(-1, s.capacity)
        count = s.neighbor_count.numpy()
        pairs = set()
        for i in range(len(count)):
            for j in index[i, :count[i]]:
                pairs.add((min(i, int(j)), max(i, int(j))))
        return pairs

    def neighbor_rows(self):
        """(index (N, capacity), count (N,), shear (N, capacity)) of the list, numpy."""
        s = self.state_data
        return (s.neighbor_index.numpy().reshape(-1, s.capacity), s.neighbor_count.numpy(),
                s.neighbor_shear.numpy().reshape(-1, s.capacity).astype(np.float64))

    def contact_state(self):
        """Touching pairs' contacts (beside their intact bonds if those are 'parallel', not
        while a 'takeover' bond is intact): pairs (P,2) i<j, normal_force (P,) [N/m],
        shear_force (P,) [N/m] (force on j along perp(n), n from i to j)."""
        index, count, shear = self.neighbor_rows()
        x = self.state().position
        r = self.scene.radius
        rows = np.repeat(np.arange(len(count)), count)
        cols = np.concatenate([np.arange(c) for c in count]) if len(count) else np.zeros(0, int)
        i, j, fs = rows, index[rows, cols].astype(np.int64), shear[rows, cols]
        keep = j > i
        i, j, fs = i[keep], j[keep], fs[keep]
        overlap = r[i] + r[j] - np.linalg.norm(x[j] - x[i], axis=1)
        touching = overlap > 0
        if self.model.bond_count and self.scene.bonds.formation == "takeover":
            # a takeover bond replaces its contact while intact (a parallel one acts beside it)
            bonded = self.bond_state()
            intact = bonded.pairs[bonded.intact]
            key = i * len(r) + j
            touching &= ~np.isin(key, intact[:, 0] * len(r) + intact[:, 1])
        return SimpleNamespace(pairs=np.stack([i[touching], j[touching]], axis=1).reshape(-1, 2),
                               normal_force=self.scene.contact.normal_stiffness * overlap[touching],
                               shear_force=fs[touching])

    def unbalanced_force_ratio(self, contacts=None):
        """Mean resultant force on the disks over the mean contact normal force (the usual
        quasi-static criterion). The local damping is taken out of the stored force.
        ``contacts``: a contact_state() already taken at this step (saves recomputing it)."""
        st = self.state()
        force = st.force
        if self.local_damping > 0.0:
            factor = 1.0 - self.local_damping * np.sign(force) * np.sign(st.velocity)
            force = force / factor
        contacts = self.contact_state() if contacts is None else contacts
        forces = [contacts.normal_force]
        if self.model.bond_count:
            b = self.bond_state()
            forces.append(np.abs(b.normal_force[b.intact]))
        mean_contact = np.mean(np.concatenate(forces)) if sum(len(f) for f in forces) else 0.0
        if mean_contact == 0.0:
            return float("inf")
        return float(np.mean(np.linalg.norm(force, axis=1)) / mean_contact)

    def wall_state(self):
        """Walls: position (n . x [m]), velocity [m/s], force (normal force from the disks
        [N/m]) and contacts (count) at the last force evaluation, after which each wall
        moved by velocity * dt."""
        if self.model.wall_count and not self._servo_walls:
            self._sum_wall_forces()  # from the disk forces of the last evaluation
        s = self.state_data
        return SimpleNamespace(position=s.wall_position.numpy().astype(np.float64),
                               velocity=s.wall_velocity.numpy().astype(np.float64),
                               force=s.wall_force.numpy().astype(np.float64),
                               contacts=s.wall_contacts.numpy())

    def bond_state(self):
        """Bonds (numpy): pairs, intact (bool), break_step (-1 if intact), break_time [s],
        break_position (B,2) [m], break_mode (0 none, 1 tension, 2 compression, 3 shear,
        4 rolling), normal_force [N/m], shear_force [N/m], moment [N m/m]."""
        s = self.state_data
        return SimpleNamespace(
            pairs=self.model.bond_pairs.copy(), intact=s.bond_intact.numpy().astype(bool),
            break_step=s.bond_break_step.numpy(), break_time=s.bond_break_time.numpy().astype(np.float64),
            break_position=s.bond_break_position.numpy().astype(np.float64),
            break_mode=s.bond_break_mode.numpy(),
            normal_force=s.bond_normal_force.numpy().astype(np.float64),
            shear_force=s.bond_shear_force.numpy().astype(np.float64),
            moment=s.bond_moment.numpy().astype(np.float64))
