"""The observed range of every named intermediate: the integer twin instrumented to record them.

:class:`RangeProbe` holds the declared rows of ``spec["ranges"]`` and the
min/max seen of each; :class:`ProbedTwin` is the twin recording every
intermediate it computes, so that a replayed fuzz corpus (:mod:`gen.checks.replay`)
checks the declared ranges against everything the fuzzer reached.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from dataclasses import dataclass, field

from gen.codegen.fixedpoint import sat, shr_rnd
from gen.codegen.spectypes import Range, Spec
from gen.twins import fixed
from gen.twins.state import Ctrl, Observer
from gen.twins.twin import Twin


@dataclass
class RangeProbe:
    """Observed min/max of every named intermediate, against the declared rows of spec["ranges"]."""

    rows: dict[str, Range]
    lo: dict[str, int] = field(default_factory=dict)
    hi: dict[str, int] = field(default_factory=dict)
    count: dict[str, int] = field(default_factory=dict)
    unknown: set[str] = field(default_factory=set)

    @classmethod
    def of(cls, spec: Spec) -> RangeProbe:
        rows: dict[str, Range] = {}
        for row in spec["ranges"]:
            if row["name"] in rows:
                raise ValueError(f"range row {row['name']} declared twice")
            rows[row["name"]] = row
        return cls(rows)

    def see(self, name: str, v: int) -> None:
        if name not in self.rows:
            self.unknown.add(name)
            return
        if name in self.count:
            self.count[name] += 1
            if v < self.lo[name]:
                self.lo[name] = v
            elif v > self.hi[name]:
                self.hi[name] = v
        else:
            self.count[name] = 1
            self.lo[name] = self.hi[name] = v

    def violations(self) -> list[str]:
        """Rows whose observed values left the declared range."""
        out = []
        for name, n in self.count.items():
            row = self.rows[name]
            if self.lo[name] < row["min_raw"] or self.hi[name] > row["max_raw"]:
                out.append(f"{row['block']}.{name}: observed [{self.lo[name]}, {self.hi[name]}] outside "
                           f"declared [{row['min_raw']}, {row['max_raw']}] ({n} values)")
        return out

    def unobserved(self) -> list[str]:
        """Declared rows no value was recorded for."""
        return [f"{r['block']}.{n}" for n, r in self.rows.items() if n not in self.count]

    def table(self) -> str:
        """Declared and observed ranges, one line per row, with the share of the range reached."""
        lines = [f"{'row':34s} {'declared':>45s} {'observed':>45s} {'count':>9s}"]
        for name, r in self.rows.items():
            obs = f"[{self.lo[name]}, {self.hi[name]}]" if name in self.count else "-"
            decl = f"[{r['min_raw']}, {r['max_raw']}]"
            lines.append(f"{r['block'] + '.' + name:34s} {decl:>45s} {obs:>45s} {self.count.get(name, 0):9d}")
        return "\n".join(lines)


class ProbedTwin(Twin):
    """The integer twin, recording every intermediate of spec["ranges"] into a RangeProbe.

    Gains are recognised by their constant and shift (the (NAME, NAME_SHIFT) pairs of
    the spec), table samples and interpolation differences by the table being read;
    the few named locals of the observer, predictor, stabiliser and supervisor are
    recomputed from the arguments with the twin's own expressions. Use inside
    :meth:`probing`, which routes the twin's module-level primitives through the probe.
    """

    def __init__(self, spec: Spec, probe: RangeProbe) -> None:
        super().__init__(spec)
        self.probe = probe
        c = self.c
        self.gains = {(c[n], c[f"{n}_SHIFT"]): n.lower() for n in c if f"{n}_SHIFT" in c}
        self._table = ""
        self.fr.see = probe.see  # the friction observer's and the gentle close's named intermediates

    @contextlib.contextmanager
    def probing(self) -> Iterator[ProbedTwin]:
        """Route cf_gain and cf_lerp of gen.twins.fixed through the probe for the duration."""
        gain, lerp = fixed.cf_gain, fixed.cf_lerp
        see = self.probe.see

        def probed_gain(x: int, c: int, s: int) -> int:
            name = self.gains.get((c, s))
            r = gain(x, c, s)
            if name is None:
                self.probe.unknown.add(f"gain c={c} s={s}")
            else:
                see(f"{name}_product", x * c)
                see(f"{name}_out", r)
            return r

        def probed_lerp(a: int, b: int, w: int) -> int:
            see(f"{self._table}_lerp_diff", b - a)
            return lerp(a, b, w)

        fixed.cf_gain, fixed.cf_lerp = probed_gain, probed_lerp
        try:
            yield self
        finally:
            fixed.cf_gain, fixed.cf_lerp = gain, lerp

    # interp
    def _axis_pos(self, pos: int, last_cell: int) -> tuple[int, int]:  # type: ignore[override]
        self.probe.see("axis_position", pos)
        return Twin._axis_pos(pos, last_cell)

    def launch_lookup(self, pedal: int, key: str) -> int:
        self._table = "launch"  # its cf_lerp's difference is the row launch_lerp_diff
        return super().launch_lookup(pedal, key)

    def _corner_weights(self, we: int, wc: int) -> tuple[int, int, int, int]:
        w = super()._corner_weights(we, wc)
        for x in w:
            self.probe.see("corner_weight", x)
        return w

    def _corner_sum(self, name: str, ie: int, ic: int, w: tuple[int, int, int, int], *it: int) -> int:
        v = super()._corner_sum(name, ie, ic, w, *it)
        self.probe.see(f"{name}_corner_sum", v)
        return v

    def _corner(self, name: str, ie: int, ic: int, w: tuple[int, int, int, int], *it: int) -> int:
        v = super()._corner(name, ie, ic, w, *it)
        self._table = name
        self.probe.see(f"{name}_sample", v)
        return v

    # observer, predictor, stabiliser
    def observer_step(self, o: Observer, omega_bar: int, gamma_e_bar: int) -> None:
        c, see = self.c, self.probe.see
        w = sat(o.omega_hat, c["SPEED_STATE_MIN"], c["SPEED_STATE_MAX"])
        g = sat(o.gamma_c_hat, c["TORQUE_STATE_MIN"], c["TORQUE_STATE_MAX"])
        see("omega_hat", w)
        see("gamma_c_hat", g)
        see("e_w", sat(omega_bar, c["SPEED_STATE_MIN"], c["SPEED_STATE_MAX"]) - w)
        see("e_g", sat(gamma_e_bar, c["TORQUE_STATE_MIN"], c["TORQUE_STATE_MAX"]) - g)
        super().observer_step(o, omega_bar, gamma_e_bar)

    def predict(self, o: Observer, gamma_e_bar_delayed: int) -> int:
        r = super().predict(o, gamma_e_bar_delayed)
        self.probe.see("omega_pred", r)
        return r

    def stab(self, y1: int, y1_ref: int) -> int:
        c = self.c
        self.probe.see("e", sat(y1, c["SLIP_MIN"], c["SLIP_MAX"]) - sat(y1_ref, c["SLIP_MIN"], c["SLIP_MAX"]))
        return super().stab(y1, y1_ref)

    # supervisor
    def _idle(self, s: Ctrl, pedal: int, y1: int, y1_fric: int, omega_pred: int) -> None:
        self.probe.see("y1", y1)
        super()._idle(s, pedal, y1, y1_fric, omega_pred)

    def _open_loop(self, s: Ctrl, pedal: int, y1_paper: int, y1_fric: int, omega_pred: int) -> None:
        c = self.c
        tdc = self.tdc.is_tdc(s)
        gamma_e = self.launch_lookup(pedal, "engine")
        gamma_c_hat = self.tdc.fric_torque(s) if tdc else sat(s.obs.gamma_c_hat, c["TORQUE_STATE_MIN"],
                                                           c["TORQUE_STATE_MAX"])
        self.probe.see("y1", y1_fric if tdc else y1_paper)
        self.probe.see("dgamma_c", gamma_c_hat - shr_rnd(gamma_e * c["CF_RATIO"], c["CF_RATIO_SHIFT"]))
        super()._open_loop(s, pedal, y1_paper, y1_fric, omega_pred)

    def k_corr_of(self, cmd: int, est: int) -> int:
        if est > 0:
            rem = cmd * 16384
            for bit in range(16):
                part = est << (15 - bit)
                self.probe.see("k_corr_search_part", part)
                self.probe.see("k_corr_search_remainder", rem)
                if part <= rem:
                    rem -= part
        return super().k_corr_of(cmd, est)

    def _optimal(self, s: Ctrl, pedal: int, y1_paper: int, y1_fric: int, omega_pred: int) -> None:
        c = self.c
        tdc = self.tdc.is_tdc(s)
        y1 = y1_fric if tdc else y1_paper
        self.probe.see("y1", y1)
        if s.k < c["HORIZON_STEPS"] and omega_pred >= c["STALL_GUARD"]:
            if tdc:
                gamma_c_ref, y1_ref = Twin.interp_traj(self, s.cell, (s.k + c["LAG_STEPS"]) & 0xFFFF, s.k)
            else:
                gamma_c_ref, y1_ref = Twin.interp_traj(self, s.cell, s.k)
            k_corr = sat(s.k_corr, c["KCORR_MIN"], c["KCORR_MAX"])
            self.probe.see("k_corr_times_gamma_c_ref", k_corr * gamma_c_ref)
            self.probe.see("cmd", shr_rnd(k_corr * gamma_c_ref, 14) + Twin.stab(self, y1, y1_ref))
        super()._optimal(s, pedal, y1_paper, y1_fric, omega_pred)

