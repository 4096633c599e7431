"""The naive baseline of the core benchmark: every step rebuilds the hash grid and queries
it for all candidates of every disk, with no neighbour list and no tangential history
(frictionless normal springs), then the same velocity-Verlet kernels as mhwarp.
Benchmark-only code: the package never uses it."""


import functools

import warp as wp

from mhwarp.kernels.integrate import make_integrator


@functools.cache
def make_naive_forces(dtype):
    vec = wp.types.vector(2, dtype)

    @wp.kernel(module="unique")
    def positions_to_points(position: wp.array(dtype=vec), points: wp.array(dtype=wp.vec3)):
        i = wp.tid()
        p = position[i]
        points[i] = wp.vec3(wp.float32(p[0]), wp.float32(p[1]), wp.float32(0.0))

    @wp.kernel(module="unique")
    def naive_forces(grid: wp.uint64, points: wp.array(dtype=wp.vec3), query_radius: float,
                     position: wp.array(dtype=vec), radius: wp.array(dtype=dtype), stiffness: dtype,
                     wall_count: int, wall_normal: wp.array(dtype=vec), wall_position: wp.array(dtype=dtype),
                     force: wp.array(dtype=vec), torque: wp.array(dtype=dtype)):
        i = wp.tid()
        xi = position[i]
        ri = radius[i]
        f = vec(dtype(0.0), dtype(0.0))
        query = wp.hash_grid_query(grid, points[i], query_radius)
        j = int(0)
        while wp.hash_grid_query_next(query, j):
            if j != i:
                d = xi - position[j]
                dist = wp.length(d)
                overlap = ri + radius[j] - dist
                if overlap > dtype(0.0):
                    f = f + stiffness * overlap * d / dist
        for w in range(wall_count):
            overlap = ri - (wp.dot(wall_normal[w], xi) - wall_position[w])
            if overlap > dtype(0.0):
                f = f + stiffness * overlap * wall_normal[w]
        force[i] = f
        torque[i] = dtype(0.0)

    return positions_to_points, naive_forces


class NaiveStepper:
    """Advances the disks of an mhwarp Simulation with the naive step (its own copy of the state)."""

    def __init__(self, sim):
        self.sim = sim
        m, s = sim.model, sim.state_data
        self.device = sim.device
        self.dtype = m.dtype
        self.position = wp.clone(s.position)
        self.velocity = wp.clone(s.velocity)
        self.angle = wp.clone(s.angle)
        self.angular_velocity = wp.clone(s.angular_velocity)
        self.force = wp.zeros_like(s.force)
        self.torque = wp.zeros_like(s.torque)
        self.at_build = wp.clone(s.position)
        self.status = wp.zeros_like(s.status)
        self.rebuild_flag = wp.zeros_like(s.rebuild_flag)
        self.points = wp.zeros(m.particle_count, dtype=wp.vec3, device=self.device)
        self.grid = wp.HashGrid(sim.state_data.grid_dim, sim.state_data.grid_dim, 1, device=self.device)
        self.grid.reserve(m.particle_count)
        self.cell = float(2.0 * sim.scene.radius.max())
        if m.pdtype != m.dtype:
            raise ValueError("the naive baseline holds positions in the force dtype: it has no 'mixed' variant "
                             "(use --no-baseline with --precision mixed)")
        self.k_points, self.k_forces = make_naive_forces(self.dtype)
        self.k_kick_drift, self.k_kick = make_integrator(self.dtype, False)
        self.graph = None

    def _forces(self):
        m = self.sim.model
        wp.launch(self.k_points, m.particle_count, [self.position, self.points], device=self.device)
        self.grid.build(self.points, self.cell)
        wp.launch(self.k_forces, m.particle_count, [
            self.grid.id, self.points, self.cell, self.position, m.radius,
            self.dtype(self.sim.scene.contact.normal.stiffness), m.wall_count, m.wall_normal,
            self.sim.state_data.wall_position, self.force, self.torque], device=self.device)

    def step(self):
        m, dt, dtype = self.sim.model, self.sim.dt, self.dtype
        zero = m.vec(0.0, 0.0)
        wp.launch(self.k_kick_drift, m.particle_count, [
            self.status, self.rebuild_flag, dtype(dt), zero, dtype(1e30), m.inverse_mass, m.inverse_inertia,
            self.force, self.torque, self.position, self.velocity, self.angle, self.angular_velocity,
            self.at_build, 0], device=self.device)
        self._forces()
        wp.launch(self.k_kick, m.particle_count, [
            self.status, dtype(dt), zero, m.inverse_mass, m.inverse_inertia, self.force,
            self.torque, self.position, self.velocity, self.angular_velocity, 0], device=self.device)

    def run(self, steps):
        graph_steps = self.sim.graph_steps
        if self.device.is_cuda and steps % graph_steps == 0:
            if self.graph is None:
                with wp.ScopedCapture(device=self.device, force_module_load=True) as capture:
                    for _ in range(graph_steps):
                        self.step()
                self.graph = capture.graph
            for _ in range(steps // graph_steps):
                wp.capture_launch(self.graph)
        else:
            for _ in range(steps):
                self.step()
