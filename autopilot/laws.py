"""The laws in force: the binding in force (``params/binding.py``) and what is built from it, the attitude law, the
mixer and the estimator, changed only at a step boundary, and the bound of the adaptive gain in flight
(``control/gain_bound.py``)."""

from __future__ import annotations

import collections
import queue
import threading

from autopilot.control.gain_bound import GainBound
from autopilot.control.limits_process import IN_PROCESS, ProcessLimits
from autopilot.estimator import make_estimator
from autopilot.params.binding import BindError, Binding, BindingNotReady, bind
from protocols.kinds import EstimatorMode


class InForce:
    """The binding in force and what is built from it: the attitude law, the mixer, the estimator.

    Changes come only through :meth:`set_param` (a command, at a step boundary): bound first, then put
    in force and stored together, or refused with :class:`BindError` and nothing changes. A change made on
    the store by another path is bound at the next boundary or undone (:meth:`bind_foreign_change`).
    Bindings made ahead on other threads (:meth:`propose`) are kept for the boundary, which then only
    compares values. With ``defer`` (real time) a boundary never binds itself: a binding it does not find
    made (30 to 60 ms of the stability limit's search) is made on the binder's thread, and the change waits
    for a later boundary (:class:`BindingNotReady`); in lockstep the boundary binds, so that a run is the
    same whatever the host does. In real time the stability limits of a binding are searched in a child
    process (``control/limits_process.py``): the thread that binds (the zenoh or MAVLink thread preparing a
    set, the binder's) waits for them without the interpreter's lock, so the loop is not held up.
    """

    def __init__(self, store, *, rate_hz: float, delay_samples: int, kinematics: str, say=print,
                 defer: bool = False) -> None:
        self.store, self.say = store, say
        self.rate_hz, self.delay_samples, self.kinematics = rate_hz, delay_samples, kinematics
        self.limits = ProcessLimits(say) if defer else IN_PROCESS
        self.binding = bind(store.as_dict(), rate_hz=rate_hz, delay_samples=delay_samples, kinematics=kinematics)
        b = self.binding
        self.controller = b.make_controller(b.controller)
        self.controller_kind = b.controller
        self.mixer = b.mixer
        self.estimator_mode = b.estimator
        self.est = self._make_estimator()
        self.start_from: tuple[float, float] | None = None  # a switch of law waiting for its first step
        self._prepared: collections.deque[Binding] = collections.deque(maxlen=8)
        self.defer = defer
        self._refused: collections.deque[tuple[dict, BindError]] = collections.deque(maxlen=8)
        self._jobs: queue.SimpleQueue[dict] = queue.SimpleQueue()
        self._asked: list[dict] = []  # values handed to the binder, not bound yet
        self._binder: threading.Thread | None = None
        self._own_change = False
        self.foreign_change = False
        # the bound of K in force (control/gain_bound.py); a hold longer than the sensor timeout is an outage
        self.bound = GainBound(rate_hz, delay_samples, say, outage_s=b.failsafe.sensor_timeout_s)
        self.bound.apply(b, self.controller, -1.0)
        store.subscribe(self._on_param)

    def reset_law(self) -> None:
        """The law back to its initial state, under the bound in force without a limit cycle's ceiling (at
        arming, a takeoff, release)."""
        self.bound.reset()
        self.bound.apply(self.binding, self.controller, -1.0)
        self.controller.reset()

    def limit_cycle(self, t_s: float) -> None:
        """The saturation monitor saw the law in a limit cycle (``commander/failsafe.py``): its bound is halved."""
        self.bound.limit_cycle(t_s, self.controller)
        self.bound.apply(self.binding, self.controller, t_s)

    def answered(self, time_usec: int, t_s: float) -> None:
        """The loop answered the sample of ``time_usec`` (real time: its holds are the delay measured)."""
        self.bound.delay.answered(time_usec)
        self.bound.apply(self.binding, self.controller, t_s)

    def _make_estimator(self):
        if self.estimator_mode == EstimatorMode.IMU:
            est = make_estimator("ekf", **self.binding.estimator_options)
        else:
            est = make_estimator("truth")
        est.defer_covariance = True  # the loop calls after_reply() -> est.post_step()
        return est

    def propose(self, changes: dict) -> Binding:
        """The binding with ``changes`` (checked values) over the values in force; :class:`BindError`."""
        values = dict(self.binding.values)
        values.update(changes)
        b = self._made(values)
        if b is not None:
            return b
        b = bind(values, rate_hz=self.rate_hz, delay_samples=self.delay_samples, kinematics=self.kinematics,
                 limits=self.limits)
        self._prepared.append(b)
        return b

    def _made(self, values: dict) -> Binding | None:
        for b in tuple(self._prepared):
            if b.values == values:
                return b
        return None

    def at_boundary(self, changes: dict) -> Binding:
        """The binding :meth:`propose` gives, at a step boundary: made already, or (``defer``) asked of the
        binder's thread and :class:`BindingNotReady` until it is; :class:`BindError` when it cannot be."""
        if not self.defer:
            return self.propose(changes)
        values = dict(self.binding.values)
        values.update(changes)
        b = self._made(values)
        if b is not None:
            return b
        for v, err in tuple(self._refused):
            if v == values:
                raise err
        if values not in self._asked:
            self._asked.append(values)
            self._jobs.put(values)
            if self._binder is None:
                self._binder = threading.Thread(target=self._bind_asked, name="binder", daemon=True)
                self._binder.start()
        raise BindingNotReady

    def _bind_asked(self) -> None:
        """The binder's thread: bind what the boundary asked for, keep the result (or the refusal) for it."""
        while True:
            values = self._jobs.get()
            try:
                self._prepared.append(bind(values, rate_hz=self.rate_hz, delay_samples=self.delay_samples,
                                           kinematics=self.kinematics, limits=self.limits))
            except BindError as e:
                self._refused.append((values, e))
            except Exception as e:  # a defect: refused all the same, with what it was
                self._refused.append((values, BindError("the binding", (), f"{type(e).__name__}: {e}",
                                                        "values that bind")))
            finally:
                try:
                    self._asked.remove(values)
                except ValueError:
                    pass

    def set_param(self, name: str, value, *, armed: bool, last_v: tuple, held: bool) -> None:
        """Bind ``name = value`` (checked) with the rest, put it in force and store it; BindError if not."""
        if value == self.binding.values[name]:
            return
        b = self.at_boundary({name: value})
        self.adopt(b, armed=armed, last_v=last_v, held=held)
        self._store({name: value})

    def _store(self, changes: dict) -> None:
        """Put bound values in the store (the observers hear of them in this thread)."""
        self._own_change = True
        try:
            self.store.apply_overrides(changes, source="binding")
        finally:
            self._own_change = False

    def adopt(self, b: Binding, *, armed: bool, last_v: tuple, held: bool) -> None:
        """Put a checked binding in force: gains go to the running law (bumpless), a new law starts from
        the old one's output, the mixer, trim and bound follow. Everything that can fail is built first."""
        controller = None
        if b.controller != self.controller_kind:
            controller = b.make_controller(b.controller)
        else:
            new, old = b.gains(b.controller), self.binding.gains(b.controller)
            changed = {k: x for k, x in new.items() if old.get(k) != x}
            if changed:
                self.controller.set_gains(**changed)  # checks both axes before either changes
        restart_est = b.estimator != self.estimator_mode or b.estimator_options != self.binding.estimator_options
        self.binding = b
        self.mixer = b.mixer
        if controller is not None:
            self.controller = controller
            self.controller_kind = b.controller
            if armed:  # the new law starts from the old one's output, on the inputs of its first step
                self.start_from = (last_v[0], last_v[1])
        self.bound.in_force = None  # the new binding's bound, lowered as before, from the next step
        self.bound.apply(b, self.controller, -1.0)
        if restart_est:
            self.estimator_mode = b.estimator
            self.est = self._make_estimator()
            self.est.set_held(held)
            self.say(f"estimator restarted ({b.estimator})")

    def _on_param(self, name: str, old, new) -> None:
        if not self._own_change:  # the store was changed by another path than the commands
            self.foreign_change = True

    def bind_foreign_change(self, *, armed: bool, last_v: tuple, held: bool) -> None:
        """A change made on the store directly: bind it, or put the store back to the values in force (real
        time: at a later boundary when its binding is still being made)."""
        values = self.store.as_dict()
        try:
            b = self.at_boundary(values)
        except BindingNotReady:
            return  # foreign_change stays: a later boundary binds it
        except ValueError as e:  # BindError too
            self._undo(values, e)
            return
        self.foreign_change = False
        try:
            if armed and b.estimator_options != self.binding.estimator_options:
                raise ValueError("the estimator's parameters can change only while disarmed")
            self.adopt(b, armed=armed, last_v=last_v, held=held)
        except ValueError as e:  # BindError too
            self._undo(values, e)

    def _undo(self, values: dict, why: Exception) -> None:
        """The store back to the values in force, and why."""
        self.foreign_change = False
        self._store({name: v for name, v in self.binding.values.items() if values[name] != v})
        self.say(f"a parameter change outside the command path was undone: {why}")
