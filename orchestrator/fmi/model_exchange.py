"""A model-exchange instance between communication points: `ContinuousTime` integrates it
with fmpy's CVode wrapper (the solver of fmpy's `simulate_fmu`), handling its time, state and
step events (FMI 2.0 sec. 3.1, FMI 3.0 sec. 3.1). `orchestrator.fmi.Instance` creates one when a
model-exchange instance leaves initialisation mode; nothing else uses it.
"""
from __future__ import annotations

import contextlib

from fmpy.fmi1 import FMICallException
from fmpy.sundials import CVodeSolver

DEFAULT_RELATIVE_TOLERANCE = 1e-6  # of CVode for a model-exchange unit (fmpy's simulate_fmu: 1e-5)


class _HeldInputs:
    """The inputs of a model-exchange unit between communication points: held (the master
    sets them at each point), so fmpy's CVodeSolver has nothing to apply."""

    def apply(self, time: float, **_) -> None:
        pass


class _CVode(CVodeSolver):
    """fmpy's CVodeSolver whose right-hand side and root functions stop the integration
    when an FMI call fails (CVode callbacks cannot raise: fmpy's would go on with garbage
    derivatives); the FMICallException is kept in `failure`."""

    failure: FMICallException | None = None

    def f(self, t, y, ydot, user_data):
        try:
            return super().f(t, y, ydot, user_data)
        except FMICallException as exc:
            self.failure = exc
            return -1  # unrecoverable: CVode returns CV_RHSFUNC_FAIL

    def g(self, t, y, gout, user_data):
        try:
            return super().g(t, y, gout, user_data)
        except FMICallException as exc:
            self.failure = exc
            return -1


class ContinuousTime:
    """A model-exchange instance in continuous-time mode, integrated from one communication
    point to the next by CVode (fmpy.sundials, set up as fmpy's simulate_fmu sets it up:
    BDF, dense Newton, abstol = rtol x the states' nominals) with the instance's
    relative_tolerance (DEFAULT_RELATIVE_TOLERANCE if None).

    Events as the FMU declares them (FMI 2.0 sec. 3.1, FMI 3.0 sec. 3.1): time events
    (nextEventTime), state events (event indicators, CVode's root finding) and step events
    (completedIntegratorStep when needsCompletedIntegratorStep) stop the integration at
    their time, then event mode and the discrete-state iteration run and the integration
    restarts. CVode also restarts at every communication point, where the inputs may jump.
    An FMU asking to terminate or a failing integration stops the run with an FMUError.
    """

    def __init__(self, instance, t: float):
        """instance: the orchestrator.fmi.Instance, just out of initialisation mode; t: its time (s)."""
        self.instance = instance
        self.fmu = fmu = instance.slave
        md = instance.md
        self.next_event: float | None = None
        self.time = t  # s: the FMU's time
        self._update = fmu.updateDiscreteStates if instance.fmi3 else fmu.newDiscreteStates
        self._step_events = bool(md.modelExchange.needsCompletedIntegratorStep)
        self._discrete_update(t)
        tolerance = instance.relative_tolerance or DEFAULT_RELATIVE_TOLERANCE
        try:
            self.solver = _CVode(nx=md.numberOfContinuousStates, nz=md.numberOfEventIndicators,
                                 get_x=fmu.getContinuousStates, set_x=fmu.setContinuousStates,
                                 get_dx=fmu.getContinuousStateDerivatives if instance.fmi3 else fmu.getDerivatives,
                                 get_z=fmu.getEventIndicators, get_nominals=fmu.getNominalsOfContinuousStates,
                                 set_time=fmu.setTime, input=_HeldInputs(), startTime=t,
                                 relativeTolerance=tolerance)
        except FMICallException:
            raise
        except Exception as exc:  # fmpy raises a bare Exception when a CVode set-up call fails
            raise instance.failure("CVode's set-up", t, f"the integrator could not start ({exc})") from None

    @contextlib.contextmanager
    def event_mode(self):
        """`with continuous_time.event_mode():` set what needs event mode (at the FMU's
        current time); then the event iteration and back to continuous-time mode."""
        self.fmu.enterEventMode()
        yield
        self._discrete_update(self.time)

    def _discrete_update(self, t: float) -> None:
        """The event iteration (the FMU is in event mode), then continuous-time mode."""
        again = True
        while again:
            again, terminate, _, _, defined, next_time = self._update()
            if terminate:
                raise self.instance.failure("the event iteration", t, "the FMU asked to terminate the simulation")
        if defined and next_time <= t + 1e-12 * max(1.0, abs(t)):
            raise self.instance.failure("the event iteration", t, f"the FMU set its next time event to "
                                        f"t = {next_time:.6g} s, not after the current time")
        self.next_event = next_time if defined else None
        self.fmu.enterContinuousTimeMode()

    def advance(self, t: float, t_end: float) -> None:
        """Integrate from t to t_end (s) with the inputs held, stopping at every event."""
        solver, eps = self.solver, 1e-12 * max(1.0, abs(t_end))
        solver.reset(t)  # the inputs may have jumped at t
        time = t
        while time < t_end - eps:
            time_event = self.next_event is not None and self.next_event <= t_end + eps
            target = max(self.next_event, time) if time_event else t_end
            state_event = step_event = False
            if target > time + eps:  # else a time event now
                state_event, time = self._integrate(time, target)
                step_event = self._step_events and self._completed_step(time)
            time_event = time_event and time >= target - eps
            if time_event or state_event or step_event:
                self.fmu.enterEventMode()
                self._discrete_update(time)
                solver.reset(time)
        self.fmu.setTime(t_end)
        self.time = t_end

    def _completed_step(self, t: float) -> bool:
        """completedIntegratorStep: True if the FMU asks for event mode."""
        enter_event_mode, terminate = self.fmu.completedIntegratorStep()
        if terminate:
            raise self.instance.failure("completedIntegratorStep", t, "the FMU asked to terminate the simulation")
        return enter_event_mode

    def _integrate(self, t: float, target: float) -> tuple[bool, float]:
        """CVode from t towards target: (a state event stopped it, the time reached)."""
        try:
            state_event, _, time = self.solver.step(t, target)
        except FMICallException:
            raise
        except Exception as exc:  # CVode failed (fmpy raises RuntimeError, or fails to format it)
            failure, self.solver.failure = self.solver.failure, None
            if failure is not None:
                raise failure from None
            raise self.instance.failure("CVode", t, f"the integration failed ({exc}): a smaller "
                                        "relative_tolerance or step_size may help") from None
        self.fmu.setTime(time)
        return state_event, time
