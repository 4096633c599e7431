"""Scenes shared by the stored CPU references and the device-agreement tests."""

import numpy as np

import mhwarp
from conftest import random_disks

REFERENCE_STEPS = 300


def reference_scene(name, precision, perturbation=0.0):
    """``perturbation``: relative change of the initial positions (to measure how much the
    run amplifies one rounding error)."""
    rng = np.random.default_rng(99)
    if name == "gas":
        position, radius = random_disks(rng, 200, 0.15, 0.002, 0.006)
        scene = mhwarp.Scene(position=position * (1 + perturbation), radius=radius, precision=precision,
                             velocity=rng.normal(0.0, 2.0, size=(200, 2)),
                             angular_velocity=rng.normal(0.0, 50.0, size=200))
        scene.walls = mhwarp.Walls.box(0.0, 0.15, 0.0, 0.15, friction=0.3)
        return scene
    r = 0.00375
    gx, gy = np.meshgrid(np.arange(8), np.arange(8))
    position = np.stack([gx.ravel() * 2 * r, gy.ravel() * 2 * r], axis=1)
    scene = mhwarp.Scene(position=position, radius=np.full(64, r), precision=precision,
                         velocity=rng.normal(0.0, 0.5, size=(64, 2)))
    scene.bonds = mhwarp.Bonds.at_contacts(scene, beta=0.8)
    scene.position = scene.position * (1 + perturbation)
    return scene
