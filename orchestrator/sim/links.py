"""Link impairments on connections: transport delay, jitter, dropouts, sensor noise, quantisation.

A scenario describes them in `[[links]]` tables (the format and an example: orchestrator/spec/hil.py),
each naming the connections it acts on by their target input (an input has exactly one source,
so the name is unique).

Signal path of the sample a source sends at communication step k (its output at t_k): add
noise, quantise (round to the nearest multiple of `quantum`), lose it with probability
`dropout`, else it arrives at step k + N + j_k (N = delay steps, j_k the jitter draw). At step
k the receiver gets the newest sample (by send step) that has arrived: a sample overtaken by a
newer one is discarded, as a real receiver discards stale packets. Until the first delayed
sample arrives the receiver holds the first sample sent, as if it were the initial input.

Random streams: each signal draws from its own `numpy.random.Generator`, a child of the
scenario's `SeedSequence(seed)` keyed by the signal's name (spawn key = CRC-32 of
"instance.variable"), spawned into three streams (noise, dropout, jitter) of one draw a step
each. So the same seed gives the same run, adding or changing another link changes nothing
here, and setting one impairment to zero leaves the draws of the others unchanged.
"""
from __future__ import annotations

import zlib
from collections.abc import Iterable

import numpy as np

from orchestrator.sim.hooks import Connection, Manipulator
from orchestrator.spec import checks
from orchestrator.spec.hil import LinkSpec


def signal_rngs(seed: int, name: str) -> tuple[np.random.Generator, ...]:
    """The (noise, dropout, jitter) generators of signal `name` under the scenario `seed`."""
    child = np.random.SeedSequence(seed, spawn_key=(zlib.crc32(name.encode()),))
    return tuple(np.random.default_rng(s) for s in child.spawn(3))


class _SignalLink:
    """State of one impaired signal: the samples in flight and the one the receiver holds."""

    def __init__(self, spec: LinkSpec, step_size: float, seed: int):
        self.spec = spec
        self.delay_steps = checks.steps(spec.delay, step_size)
        self.jitter_steps = checks.steps(spec.jitter, step_size)
        self.noise_rng, self.drop_rng, self.jitter_rng = signal_rngs(seed, spec.target)
        self.in_flight: list[tuple[int, int, float]] = []  # (arrival step, send step, value)
        self.held: tuple[int, float] | None = None  # (send step, value)
        self.first_step: int | None = None
        self.draw_step: int | None = None
        self.draws = (0.0, False, 0)

    def _draw(self, step: int) -> tuple[float, bool, int]:
        # One draw from each stream per step (also when its impairment is zero), so the streams
        # stay aligned; a repeated call at the same step re-uses the draws and replaces the sample.
        if step != self.draw_step:
            self.draw_step = step
            self.draws = (
                float(self.noise_rng.standard_normal()),
                bool(self.drop_rng.random() < self.spec.dropout),
                int(self.jitter_rng.integers(0, self.jitter_steps + 1)),
            )
        else:
            self.in_flight = [p for p in self.in_flight if p[1] != step]
        return self.draws

    def receive(self, step: int, value: float) -> float:
        """What the receiver gets at communication step `step` when the source sends `value`."""
        noise, dropped, jitter = self._draw(step)
        sample = float(value) + self.spec.noise_std * noise
        if self.spec.quantum > 0:
            sample = round(sample / self.spec.quantum) * self.spec.quantum
        if self.first_step is None:
            self.first_step = step
        if step == self.first_step:
            self.held = (step, sample)
        if not dropped:
            self.in_flight.append((step + self.delay_steps + jitter, step, sample))
        arrived = [p for p in self.in_flight if p[0] <= step]
        if arrived:
            self.in_flight = [p for p in self.in_flight if p[0] > step]
            _, sent, val = max(arrived, key=lambda p: p[1])
            if sent >= self.held[0]:
                self.held = (sent, val)
        return self.held[1]


class LinkImpairments(Manipulator):
    """Manipulator applying LinkSpecs (checked by orchestrator.spec.hil.parse_links) to the
    values passed over the connections they name.

    step_size: communication step h in s (> 0); seed: the scenario's seed (int >= 0; None
    only if no link draws random numbers). `notes` says, per link, the delay and jitter in
    whole steps actually applied.
    """

    def __init__(self, specs: Iterable[LinkSpec], step_size: float, seed: int | None):
        self.signals = {s.target: _SignalLink(s, step_size, seed or 0) for s in specs}
        self.notes = [self._describe(link, step_size) for link in self.signals.values()]

    @staticmethod
    def _describe(link: _SignalLink, h: float) -> str:
        s = link.spec
        parts = [f"delay {s.delay:g} s -> {link.delay_steps} step(s) = {link.delay_steps * h:g} s"]
        if s.jitter > 0:
            parts.append(f"jitter {s.jitter:g} s -> 0..{link.jitter_steps} extra step(s)")
        if s.dropout > 0:
            parts.append(f"dropout p = {s.dropout:g}")
        if s.noise_std > 0:
            parts.append(f"noise std {s.noise_std:g}")
        if s.quantum > 0:
            parts.append(f"quantum {s.quantum:g}")
        return f"link into {s.target}: " + ", ".join(parts) + f" (h = {h:g} s)"

    def transform(self, t: float, step_index: int, connection: Connection, value: float) -> float:
        link = self.signals.get(connection.target_input)
        return value if link is None else link.receive(step_index, value)
