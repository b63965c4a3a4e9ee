"""`RemoteInstance`: a DCP slave in soft real time (SRT), stepped by the co-simulation master
as it steps an FMU instance (the same calls: batch, enter/exit initialisation, do_step,
read_outputs, free), through DCP only.

The master state machine (DCP 1.0, the slave's states): STC_register (ALIVE ->
CONFIGURATION), the configuration (CFG_time_res, CFG_steps, CFG_input/CFG_output for the
connected inputs and the outputs, CFG_scope, the UDP network information, CFG_parameter for
the parameters), STC_prepare (-> PREPARED), STC_configure (-> CONFIGURED), STC_run (->
SYNCHRONIZING; the slave reaches SYNCHRONIZED), STC_run again at a whole second S of UNIX time
(-> RUNNING from S); at the end STC_stop and STC_deregister. In SRT the slave steps on its own
clock, at S + n h. The master sends the initial inputs once the slave is RUNNING (it holds
them until the first step's arrive, as a delayed link holds its first sample:
orchestrator/sim/links.py), then the inputs of its step k `lead` s before the slave's tick k,
and waits for the slave's outputs until `timeout` s after it. An output that arrives in that
window is used; without one the last command is held (counted in `held`). Every wait is
bounded by that window: a lost or late datagram never stops the run.

Measured per step (`points`; `samples` and `counts` over the run), on the kernel's receive
time stamps: rtt, the round trip of an INF_state probe (its RSP_state_ack) on the control
path, where no other request is pending (NaN where it was lost or none was sent); answer,
from sending the inputs to the arrival of the output used; held. Over the run: jitter
(|rtt_k - rtt_k-1|, RFC 5481's IPDV), the outputs lost (sequence ids never received), late
(arrived after the window of their step, or out of order), and the datagrams dropped
(malformed, from another sender).
"""
from __future__ import annotations

import contextlib
import math
import struct
import time
from collections.abc import Callable

import numpy as np

from orchestrator.dcp import pdu
from orchestrator.dcp.description import SlaveDescription
from orchestrator.dcp.link import Link
from orchestrator.errors import FMUError, ScenarioError

SLAVE_ID = 1                 # the dcp id the master gives its one slave (STC_register's receiver)
DATA_IN, DATA_OUT = 1, 2     # data ids: master -> slave (the connected inputs), slave -> master (outputs)
CONTROL_TIMEOUT = 0.5        # s between attempts of a control request
STATE_TIMEOUT = 10.0         # s a state change may take (PREPARING, CONFIGURING, STOPPING)
PROBE_TIMEOUT = 2.0          # s after which an unanswered INF_state probe counts as lost
NUMERIC = ("Float64", "Float32", "Int8", "Int16", "Int32", "Int64", "UInt8", "UInt16", "UInt32", "UInt64")


class _Inputs:
    """The batch of the connected inputs (fmi.Batch's interface): their values are kept and
    sent with the next step's DAT_input_output."""

    def __init__(self, instance: RemoteInstance, names: list[str]):
        self.order = list(range(len(names)))
        self._instance = instance
        instance.input_names = list(names)
        instance.inputs = [0.0] * len(names)

    def set(self, values: list) -> None:
        self._instance.inputs[:] = values


class RemoteInstance:
    """The DCP slave at `address` described by `description`, as master instance `name`, in
    steps of `step_size` s; lead, timeout: s before and after the slave's tick (see the module);
    probe_interval: steps from one INF_state probe to the next (0: none)."""

    def __init__(self, name: str, address: tuple[str, int], description: SlaveDescription, step_size: float, *,
                 lead: float | None = None, timeout: float | None = None, probe_interval: int = 1,
                 clock: Callable[[], float] = time.perf_counter, wall: Callable[[], float] = time.time):
        if "SRT" not in description.op_modes:
            raise FMUError(f"remote unit {name!r}: the slave {description.modelName!r} offers no soft real-time "
                           f"mode (its OpMode: {', '.join(description.op_modes) or 'none'}); usv-cosim drives "
                           "remote units in SRT")
        self.name, self.md, self.path = name, description, description.path
        self.variables = {v.name: v for v in description.modelVariables}
        outs = [v for v in description.modelVariables if v.causality == "output" and v.type in NUMERIC]
        self.output_names = [v.name for v in outs]
        self.output_index = {n: i for i, n in enumerate(self.output_names)}
        self.outputs = [float(v.start) if v.start is not None else 0.0 for v in outs]
        self._out_format = "<" + "".join(pdu.DATA_TYPES[v.type][1] for v in outs)
        self.input_names: list[str] = []
        self.inputs: list[float] = []
        self.numerator, self.denominator, self.steps = description.time_resolution(step_size)
        self.period = self.steps * self.numerator / self.denominator
        self.lead = self.period / 4 if lead is None else lead
        self.timeout = self.period / 4 if timeout is None else timeout
        self.clock, self.wall = clock, wall
        self.probe_interval = probe_interval
        self.state = "ALIVE"
        self.k = 0
        self._data_seq = 0
        self._last_out: int | None = None
        self._fresh = False
        self._pending: tuple[int, str, float] | None = None  # (seq, what, sent at) of a request in RUNNING
        self.rtt: list[float] = []
        self.answer: list[float] = []
        self.held: list[bool] = []
        self.received = self.lost = self.late = 0
        self._late_at: list[int] = []  # the counts at the end of each step
        self._lost_at: list[int] = []
        self.link = Link(*address, name, clock)
        try:
            self._control(lambda s: pdu.stc_register(s, SLAVE_ID, description.uuid, "SRT"), "STC_register")
            self._await("CONFIGURATION")
        except BaseException:
            self.link.close()
            raise

    # ---- the FMI-like calls of the master -----------------------------------------

    def batch(self, names: list[str]) -> _Inputs:
        for n in names:
            if self.variables[n].type not in NUMERIC:
                raise ScenarioError(f"remote unit {self.name!r}: input {n!r} is {self.variables[n].type}; "
                                    "connections carry numbers")
        return _Inputs(self, names)

    def calls(self, t: float, detail: str = ""):
        """The master's `with instance.calls(t):` (a remote unit raises FMUError itself)."""
        return contextlib.nullcontext()

    def enter_initialization(self, start_time: float, stop_time: float | None = None) -> None:
        """Nothing to do: DCP configures in CONFIGURATION, where the slave is."""

    def set(self, **values) -> None:
        """CFG_parameter for each value (in CONFIGURATION only: the slave's parameters)."""
        for name, value in values.items():
            var = self.variables.get(name)
            if var is None or var.causality != "parameter":
                raise ScenarioError(f"remote unit {self.name!r}: {name!r} is no parameter of the slave "
                                    f"{self.md.modelName!r}")
            if self.state != "CONFIGURATION":
                raise FMUError(f"remote unit {self.name!r}: parameters are set in CONFIGURATION, the slave is in "
                               f"{self.state}: a remote unit takes no events on its variables")
            self._control(lambda s: pdu.cfg_parameter(s, SLAVE_ID, var.valueReference, var.type, value),
                          f"CFG_parameter {name} = {value!r}")

    def get(self, *names: str) -> list:
        raise FMUError(f"remote unit {self.name!r}: only its outputs can be read (as the connections deliver them)")

    def read_outputs(self) -> None:
        """Nothing to do: `outputs` holds the newest output the slave sent."""

    def exit_initialization(self) -> None:
        """Configure the slave, bring it to CONFIGURED, to SYNCHRONIZED (STC_run) and to RUNNING
        from the next whole second but one (STC_run again), and send the initial inputs (the
        first step is due at that second: `wait_for_start`)."""
        c = self._control
        host, port = self.link.address
        c(lambda s: pdu.cfg_time_res(s, SLAVE_ID, self.numerator, self.denominator), "CFG_time_res")
        for pos, n in enumerate(self.input_names):
            var = self.variables[n]
            c(lambda s: pdu.cfg_input(s, SLAVE_ID, DATA_IN, pos, var.valueReference, var.type), f"CFG_input {n}")
        for pos, n in enumerate(self.output_names):
            c(lambda s: pdu.cfg_output(s, SLAVE_ID, DATA_OUT, pos, self.variables[n].valueReference),
              f"CFG_output {n}")
        data = ([DATA_IN] if self.input_names else []) + ([DATA_OUT] if self.output_names else [])
        for data_id in data:
            c(lambda s: pdu.cfg_scope(s, SLAVE_ID, data_id), f"CFG_scope {data_id}")
        if self.output_names:
            c(lambda s: pdu.cfg_steps(s, SLAVE_ID, DATA_OUT, self.steps), "CFG_steps")
            c(lambda s: pdu.cfg_network(pdu.CFG_TARGET_NETWORK_INFORMATION, s, SLAVE_ID, DATA_OUT, host, port),
              "CFG_target_network_information")
        if self.input_names:
            c(lambda s: pdu.cfg_network(pdu.CFG_SOURCE_NETWORK_INFORMATION, s, SLAVE_ID, DATA_IN, *self.link.slave),
              "CFG_source_network_information")
        self._transition(pdu.STC_PREPARE, "PREPARED")
        self._transition(pdu.STC_CONFIGURE, "CONFIGURED")
        start = math.ceil(self.wall()) + 1
        c(lambda s: pdu.stc_run(s, SLAVE_ID, "CONFIGURED", start), "STC_run")
        self._await("SYNCHRONIZED", start - self.wall())
        start = math.ceil(self.wall()) + 1
        c(lambda s: pdu.stc_run(s, SLAVE_ID, "SYNCHRONIZED", start), "STC_run")  # RUNNING now or at S: its NTF
        self.anchor = self.clock() + (start - self.wall())  # the slave's tick 0 of RUNNING on the master's clock
        if self.input_names:  # the initial inputs, which the slave holds until the first step's arrive
            self._send_inputs()

    def wait_for_start(self) -> float:
        """Wait until a margin before the first send (`lead` before the slave's first tick) and
        return that time (clock): the master's pacing counts its steps from it, so each begins
        the margin before its send, which waits for its own time (do_step)."""
        due = self.anchor - self.lead - min(0.01, (self.period - self.lead - self.timeout) / 2)
        while (wait := due - self.clock()) > 0:
            self._handle(self.link.receive(self.clock() + wait))
        if self.state not in ("SYNCHRONIZED", "RUNNING"):
            raise FMUError(f"remote unit {self.name!r}: the DCP slave is in {self.state}, not on its way to RUNNING; "
                           f"link log:\n  {self.link.log_text()}")
        return due

    def do_step(self, t: float, h: float) -> None:
        """At `lead` before the slave's tick (if not later) send the inputs and probe the link, then
        wait until `timeout` after the tick for its outputs."""
        tick = self.anchor + self.k * self.period
        self.k += 1
        self.rtt.append(float("nan"))
        self.answer.append(float("nan"))
        self.held.append(True)
        self._fresh = False
        while (p := self.link.receive(self.clock())) is not None:  # arrived between two windows
            self._handle(p, late=True)
        while (p := self.link.receive(tick - self.lead)) is not None:  # until the send time (if early)
            self._handle(p, late=True)
        sent = self.clock()
        if self.input_names:
            self._send_inputs()
        self._probe(sent)
        deadline = tick + self.timeout
        while not self._fresh and (p := self.link.receive(deadline)) is not None:
            self._handle(p, sent=sent)
        while (p := self.link.receive(self.clock())) is not None:
            self._handle(p, sent=sent)
        self._late_at.append(self.late)
        self._lost_at.append(self.lost)

    def _send_inputs(self) -> None:
        payload = b"".join(pdu.pack_value(self.variables[n].type, v) for n, v in zip(self.input_names, self.inputs))
        self.link.send(pdu.dat(self._data_seq, DATA_IN, payload))
        self._data_seq = (self._data_seq + 1) & 0xFFFF

    def free(self) -> None:
        """STC_stop and STC_deregister (bounded waits, errors ignored: the master's cleanup), close."""
        try:
            if self.state in ("SYNCHRONIZING", "SYNCHRONIZED", "RUNNING", "CONFIGURED", "PREPARED"):
                self._transition(pdu.STC_STOP, "STOPPED")
            if self.state in ("STOPPED", "CONFIGURATION"):
                self._control(lambda s: pdu.stc(pdu.STC_DEREGISTER, s, SLAVE_ID, self.state), "STC_deregister",
                              attempts=2)
                end = self.clock() + CONTROL_TIMEOUT  # its NTF_state_changed ALIVE, if it comes at once
                while self.state != "ALIVE" and (p := self.link.receive(end)) is not None:
                    self._handle(p)
        except FMUError:
            pass
        finally:
            self.link.close()

    close = free

    # ---- what was measured --------------------------------------------------------

    def points(self) -> dict[str, np.ndarray]:
        """Per step: <name>.rtt, .jitter (|rtt - the previous answered one|), .answer (s, NaN
        where none), .held (0/1), .late and .lost (the outputs counted so in the step)."""
        rtt = np.asarray(self.rtt)
        jitter = np.full(len(rtt), np.nan)
        answered = np.flatnonzero(~np.isnan(rtt))
        jitter[answered[1:]] = np.abs(np.diff(rtt[answered]))
        return {f"{self.name}.rtt": rtt, f"{self.name}.jitter": jitter, f"{self.name}.answer": np.asarray(self.answer),
                f"{self.name}.held": np.asarray(self.held, dtype=float),
                f"{self.name}.late": np.diff(self._late_at, prepend=0).astype(float),
                f"{self.name}.lost": np.diff(self._lost_at, prepend=0).astype(float)}

    def samples(self) -> dict[str, np.ndarray]:
        """The measured samples (s): rtt of the answered probes, their jitter, answer of the
        steps that got an output in their window."""
        rtt, answer = np.asarray(self.rtt), np.asarray(self.answer)
        rtt = rtt[~np.isnan(rtt)]
        return {"rtt": rtt, "jitter": np.abs(np.diff(rtt)), "answer": answer[~np.isnan(answer)]}

    def counts(self) -> dict:
        """The link's settings and counts."""
        return {
            "address": f"dcp://{self.link.slave[0]}:{self.link.slave[1]}", "slave": self.md.modelName,
            "op_mode": "SRT", "period": self.period, "lead": self.lead, "timeout": self.timeout,
            "steps": len(self.rtt), "rtt_probes_answered": int(np.sum(~np.isnan(np.asarray(self.rtt)))),
            "outputs_received": self.received, "outputs_lost": self.lost, "outputs_late": self.late,
            "steps_held": int(np.sum(self.held)), "datagrams_malformed": self.link.malformed,
            "datagrams_foreign": self.link.foreign,
        }

    # ---- the protocol -------------------------------------------------------------

    def _control(self, build: Callable[[int], bytes], what: str, attempts: int = 5) -> pdu.Pdu:
        return self.link.request(build, what, CONTROL_TIMEOUT, attempts, on_other=self._handle)

    def _transition(self, kind: int, target: str) -> None:
        """The STC PDU `kind` from the current state, then wait for `target`."""
        name = {pdu.STC_PREPARE: "STC_prepare", pdu.STC_CONFIGURE: "STC_configure", pdu.STC_STOP: "STC_stop"}[kind]
        self._control(lambda s: pdu.stc(kind, s, SLAVE_ID, self.state), name)
        self._await(target)

    def _await(self, target: str, extra: float = 0.0) -> None:
        """Wait (bounded by STATE_TIMEOUT + extra s) for the slave to reach `target`: its
        NTF_state_changed, or, where none comes within a second, its answer to INF_state."""
        end = self.clock() + STATE_TIMEOUT + max(extra, 0.0)
        while self.state != target and self.clock() < end:
            self._handle(self.link.receive(min(end, self.clock() + 1.0)))
            if self.state not in (target, "ERROR_HANDLING", "ERROR_RESOLVED") and self.clock() < end:
                answer = self._control(lambda s: pdu.basic(pdu.INF_STATE, s, SLAVE_ID), "INF_state")
                if answer.state is not None:
                    self.state = pdu.STATES[answer.state]
            if self.state in ("ERROR_HANDLING", "ERROR_RESOLVED"):
                break
        if self.state in ("ERROR_HANDLING", "ERROR_RESOLVED"):
            raise FMUError(f"remote unit {self.name!r}: the DCP slave went to {self.state} on its way to {target} "
                           f"(it failed: its own log says why); link log:\n  {self.link.log_text()}")
        if self.state != target:
            raise FMUError(f"remote unit {self.name!r}: the DCP slave did not reach {target} within "
                           f"{STATE_TIMEOUT:g} s (it is in {self.state}); link log:\n  {self.link.log_text()}")

    def _probe(self, now: float) -> None:
        """An INF_state probe of the link's round trip every `probe_interval` steps (0: none),
        unless a request is pending (the pending one is dropped as lost after PROBE_TIMEOUT)."""
        if not self.probe_interval or (self.k - 1) % self.probe_interval:
            return
        if self._pending is not None and now - self._pending[2] > PROBE_TIMEOUT:
            self.link.log.append(f"no answer to {self._pending[1]} (seq {self._pending[0]})")
            self._pending = None
        if self._pending is None:
            seq = self.link.seq()
            self._pending = (seq, "INF_state", now)
            self.link.send(pdu.basic(pdu.INF_STATE, seq, SLAVE_ID))

    def _handle(self, p: pdu.Pdu | None, sent: float | None = None, late: bool = False) -> None:
        """Take in one PDU from the slave: a state change, the answer to the pending request,
        or the slave's outputs."""
        if p is None:
            return
        if p.type_id == pdu.NTF_STATE_CHANGED:
            self.state = pdu.STATES[p.state] if p.state < len(pdu.STATES) else str(p.state)
            self.link.log.append(f"state {self.state}")
            return
        if p.type_id in (pdu.RSP_ACK, pdu.RSP_NACK, pdu.RSP_STATE_ACK, pdu.RSP_ERROR_ACK):
            if self._pending is not None and p.seq == self._pending[0]:
                seq, what, at = self._pending
                self._pending = None
                if what == "INF_state" and self.rtt:
                    self.rtt[-1] = self.link.arrival - at
                if p.type_id == pdu.RSP_NACK:
                    self.link.log.append(f"{what}: {pdu.describe(p)}")
                    if p.error == pdu.INVALID_SEQUENCE_ID:
                        self.link.next_seq = p.exp_seq
            return
        if p.type_id != pdu.DAT_INPUT_OUTPUT or p.data_id != DATA_OUT:
            return
        if len(p.payload) != struct.calcsize(self._out_format):
            self.link.malformed += 1
            self.link.log.append(f"DAT_input_output of {len(p.payload)} payload bytes "
                                 f"({struct.calcsize(self._out_format)} expected)")
            return
        self.received += 1
        if self._last_out is not None:
            ahead = (p.seq - self._last_out) & 0xFFFF
            if ahead == 0 or ahead > 0x8000:  # a duplicate or older than the one in use
                self.late += 1
                return
            self.lost += ahead - 1
        self._last_out = p.seq
        self.outputs[:] = struct.unpack(self._out_format, p.payload)
        if not self.held:
            return
        self.held[-1] = False
        if late:
            self.late += 1
        elif sent is not None and not self._fresh:
            self.answer[-1] = self.link.arrival - sent
            self._fresh = True
