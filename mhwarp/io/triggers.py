"""When writers run (after HOOMD-blue's triggers): every N steps, when a measured quantity
has advanced by an increment (an axial strain), at named events (a stage's start or end),
or any of several. A trigger answers ``fires(sim, event)``; step-based ones also give
``next_step(step)`` so that the run stops exactly there.

Every trigger saves itself: ``state_dict()`` is a JSON-ready dict of what it is and what it
has counted (an Increment's last multiple), ``load_state_dict(d)`` restores that into a
trigger of the same kind, and ``trigger_from_state_dict(d)`` makes one anew (what a
checkpoint does with its writers' triggers)."""

from __future__ import annotations

import math
import numbers


class Trigger:
    """A condition on the simulation and the event being emitted (subclasses say which)."""

    kind = None  # the name in its state dict (TRIGGER_KINDS)

    def next_step(self, step):
        """The first step after ``step`` at which this fires by itself (None: never)."""
        return None

    def fires(self, sim, event):
        """Whether the writer runs at ``event`` on ``sim`` (may count what it saw)."""
        raise NotImplementedError(f"{type(self).__name__} does not say when it fires")

    @property
    def restorable(self):
        """Whether trigger_from_state_dict can make it anew from its state dict alone."""
        return True

    def state_dict(self):
        """What it is and what it counted, as JSON-ready values."""
        raise TypeError(f"a trigger of its own ({type(self).__name__}) is saved only if it defines state_dict, "
                        "load_state_dict and from_state_dict (and is listed in TRIGGER_KINDS)")

    def load_state_dict(self, state):
        """Restore ``state`` (a state_dict of a trigger of this kind)."""
        if not isinstance(state, dict) or state.get("kind") != self.kind:
            raise ValueError(f"a {self.kind!r} trigger cannot load the state of {state!r}")


class Periodic(Trigger):
    """Every ``period`` steps (at step % period == 0), on the 'step' event."""

    kind = "periodic"

    def __init__(self, period):
        self.period = _period(period)

    def next_step(self, step):
        return (int(step) // self.period + 1) * self.period

    def fires(self, sim, event):
        return event == "step" and sim.step_count % self.period == 0

    def state_dict(self):
        return {"kind": self.kind, "period": self.period}

    def load_state_dict(self, state):
        super().load_state_dict(state)
        self.period = _period(state["period"])

    @classmethod
    def from_state_dict(cls, state):
        return cls(state["period"])


class OnEvent(Trigger):
    """At each of the named events (e.g. 'stage_end', 'stage_start')."""

    kind = "event"

    def __init__(self, *events):
        self.events = _events(events)

    def fires(self, sim, event):
        return event in self.events

    def state_dict(self):
        return {"kind": self.kind, "events": list(self.events)}

    def load_state_dict(self, state):
        super().load_state_dict(state)
        self.events = _events(state["events"])

    @classmethod
    def from_state_dict(cls, state):
        return cls(*state["events"])


class Increment(Trigger):
    """When ``quantity`` reaches the next multiple of ``increment`` (its unit), checked at
    the events ``on`` (default 'record', which the biaxial shear emits after each record;
    'step' is emitted after every run of steps): frames every 0.5 % of axial strain.
    ``quantity``: a callable of the simulation, or the name of one of the simulation's
    attributes or methods without arguments ('time' [s], 'kinetic_energy' [J/m]). ``last``:
    the multiple already written (None: it fires at its first check; a resumed run passes
    on the one it had). A named quantity is saved and made anew with the trigger; a
    callable one is the code's: its state loads into the Increment that code makes again."""

    kind = "increment"

    def __init__(self, quantity, increment, last=None, on="record"):
        if not (isinstance(quantity, str) or callable(quantity)):
            raise ValueError(f"quantity = {quantity!r}: give a callable of the simulation or the name of one of "
                             "its attributes ('time')")
        self.quantity = quantity
        self.increment = _increment(increment)
        self.last = _last(last)
        self.on = _events((on,) if isinstance(on, str) else on)

    def value(self, sim):
        """The quantity now."""
        if isinstance(self.quantity, str):
            value = getattr(sim, self.quantity)
            return float(value() if callable(value) else value)
        return float(self.quantity(sim))

    def fires(self, sim, event):
        if event not in self.on:
            return False
        index = math.floor(self.value(sim) / self.increment + 1e-9)
        if index == self.last:
            return False
        self.last = index
        return True

    @property
    def restorable(self):
        return isinstance(self.quantity, str)

    def state_dict(self):
        return {"kind": self.kind, "quantity": self.quantity if isinstance(self.quantity, str) else None,
                "increment": self.increment, "last": self.last, "on": list(self.on)}

    def load_state_dict(self, state):
        super().load_state_dict(state)
        named = state.get("quantity")
        if named is None and isinstance(self.quantity, str):
            raise ValueError(f"an Increment of {self.quantity!r} cannot load the state of one of a callable "
                             "quantity")
        if named is not None:
            if not isinstance(named, str):
                raise ValueError(f"Increment quantity = {named!r} is not the name of a quantity")
            self.quantity = named
        self.increment = _increment(state["increment"])
        self.last = _last(state["last"])
        self.on = _events(state["on"])

    @classmethod
    def from_state_dict(cls, state):
        if state.get("quantity") is None:
            raise ValueError("an Increment of a callable quantity is not made from a state dict: make it again "
                             "with its quantity and load_state_dict its state")
        return cls(state["quantity"], state["increment"], state["last"], state["on"])


class AnyOf(Trigger):
    """When any of ``triggers`` fires (each is asked, so each keeps its own count)."""

    kind = "any"

    def __init__(self, *triggers):
        if not triggers or not all(isinstance(t, Trigger) for t in triggers):
            raise ValueError(f"AnyOf{triggers!r}: give one or more triggers")
        self.triggers = triggers

    def next_step(self, step):
        steps = [s for s in (t.next_step(step) for t in self.triggers) if s is not None]
        return min(steps) if steps else None

    def fires(self, sim, event):
        return any([t.fires(sim, event) for t in self.triggers])

    @property
    def restorable(self):
        return all(t.restorable for t in self.triggers)

    def state_dict(self):
        return {"kind": self.kind, "triggers": [t.state_dict() for t in self.triggers]}

    def load_state_dict(self, state):
        super().load_state_dict(state)
        if len(state["triggers"]) != len(self.triggers):
            raise ValueError(f"an AnyOf of {len(self.triggers)} triggers cannot load the state of one of "
                             f"{len(state['triggers'])}")
        for trigger, part in zip(self.triggers, state["triggers"]):
            trigger.load_state_dict(part)

    @classmethod
    def from_state_dict(cls, state):
        return cls(*[trigger_from_state_dict(part) for part in state["triggers"]])


TRIGGER_KINDS = {t.kind: t for t in (Periodic, OnEvent, Increment, AnyOf)}


def trigger_from_state_dict(state):
    """A new trigger of ``state`` (a Trigger.state_dict)."""
    kind = state.get("kind") if isinstance(state, dict) else None
    if kind not in TRIGGER_KINDS:
        raise ValueError(f"unknown trigger {state!r}: the kinds are {sorted(TRIGGER_KINDS)}")
    return TRIGGER_KINDS[kind].from_state_dict(state)


def _period(period):
    if isinstance(period, bool) or not isinstance(period, numbers.Integral) or period <= 0:
        raise ValueError(f"period = {period!r} must be a positive whole number of steps")
    return int(period)


def _events(events):
    events = tuple(events)
    if not all(isinstance(e, str) for e in events):
        raise ValueError(f"events {events!r}: give event names ('step', 'record', 'stage_end', ...)")
    return events


def _increment(increment):
    if isinstance(increment, bool) or not isinstance(increment, numbers.Real) or not 0.0 < increment < math.inf:
        raise ValueError(f"increment = {increment!r} must be a positive number")
    return float(increment)


def _last(last):
    if last is not None and (isinstance(last, bool) or not isinstance(last, numbers.Integral)):
        raise ValueError(f"last = {last!r}: give the multiple already written (an integer) or None")
    return None if last is None else int(last)
