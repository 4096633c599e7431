"""What every owner's ``state_dict`` / ``load_state_dict`` shares (Model, State, Control,
Solver; mhwarp.simulation.Simulation puts them together): the error that names a wrong
entry, and the copies of an owner's device arrays out and in."""

from __future__ import annotations

import numpy as np
import warp as wp


class StateDictError(ValueError):
    """A state dict that its owner cannot load: ``name`` (the entry), ``problem``."""

    def __init__(self, name, problem):
        super().__init__(f"{name} {problem}")
        self.name, self.problem = name, problem

    def within(self, group):
        """The same error, its entry named inside ``group`` ('/state/position')."""
        return StateDictError(f"/{group}/{self.name.lstrip('/')}", self.problem)


def device_arrays(obj, skip=()):
    """{name: wp.array} of ``obj``'s attributes, but those named in ``skip``."""
    return {name: value for name, value in vars(obj).items() if isinstance(value, wp.array) and name not in skip}


def load_arrays(arrays, state, strict, sized=()):
    """Assign ``state``'s numpy arrays to the wp.arrays ``arrays`` {name: array} (in their
    dtype: values of another precision are rounded or widened). ``strict``: every array
    must be in ``state``; ``sized``: names whose length depends on the device's layout, left
    as they are when ``state``'s is another (returns those names)."""
    missing = [name for name in arrays if name not in state]
    if strict and missing:
        raise StateDictError(missing[0], f"is missing{f' (and {len(missing) - 1} more)' if len(missing) > 1 else ''}")
    skipped = []
    for name, array in arrays.items():
        if name not in state:
            continue
        data = np.asarray(state[name])
        if data.shape[:1] != array.shape[:1]:
            if name in sized:
                skipped.append(name)
                continue
            raise StateDictError(name, f"has {data.shape[0] if data.ndim else 'no'} rows, expected {array.shape[0]}")
        array.assign(wp.array(data, dtype=array.dtype, device=array.device))
    return skipped
