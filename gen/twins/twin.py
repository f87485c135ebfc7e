"""The bit-exact integer twin of the generated C, in Python.

Every function mirrors one C function of the templates, operation for
operation, with the constants of the same spec dict (:mod:`gen.codegen.spec`). The
tests drive the C (through cffi) and this twin with the same inputs and
demand identical integers; the twin is in turn compared with the float
reference (:mod:`gen.twins.reference`) within bounds derived from the formats.
"""

from __future__ import annotations

from typing import Any

from gen.codegen.fixedpoint import sat, shr_rnd
from gen.codegen.layout import Phase
from gen.codegen.spectypes import Spec
from gen.twins import fixed
from gen.twins.friction_twin import Friction, FrictionTwin, TdcTwin
from gen.twins.state import Cell, Ctrl, Delay, Observer


class Twin:
    """All blocks of one generated firmware, as integer Python functions."""

    def __init__(self, spec: Spec) -> None:
        self.spec = spec
        self.c = {name: item["value"] for name, item in spec["consts"].items()}
        # What the C reads from clutch_cal: the calibration's scalars under their constants' names,
        # its launch tables by member name.
        self.cal = {e["name"]: e["values"] for e in spec["cal"]}
        self.c.update({e["const"]: e["values"][0] for e in spec["cal"] if not e["length"]})
        self.tables = spec["tables"]
        self.layout = spec["layout"]
        self.ne = spec["axes"]["gamma_e0"]["samples"]
        self.nc = spec["axes"]["dgamma_c"]["samples"]
        self.nt = spec["axes"]["t"]["samples"]
        self.delay_steps = spec["design"]["delay_steps"]
        self.sig = {s["name"]: s for s in spec["inputs"] + spec["outputs"]}
        self.fr = FrictionTwin(spec)
        self.rate_n = max(1, spec["design"]["lag_steps"]) + 1
        self.tdc = TdcTwin(self)

    # ------------------------------------------------------------------ interp
    @staticmethod
    def _axis_pos(pos: int, last_cell: int) -> tuple[int, int]:
        up = pos & 0xFFFFFFFF
        i = up >> 15
        if i > last_cell:
            return last_cell, fixed.W_ONE
        return i, up & 0x7FFF

    def _corner_weights(self, we: int, wc: int) -> tuple[int, int, int, int]:
        """Twin of corner_weights: Q14 weights of the corners (ie + e, ic + c) at 2 e + c, summing to 2^14."""
        one, shift = self.c["CORNER_ONE"], self.c["CORNER_SHIFT"]
        e, c = we >> 1, wc >> 1  # we, wc in 0 .. 2^15 (safe_cell)
        w3 = (e * c + (one >> 1)) >> shift
        return sat(one - e - c + w3, 0, one), sat(c - w3, 0, one), sat(e - w3, 0, one), w3

    def _corner_sum(self, name: str, ie: int, ic: int, w: tuple[int, int, int, int], *it: int) -> int:
        """The four corners' raw samples (at time sample ``it`` of a 3-D table) weighted by ``w``: Q(frac + 14)."""
        raw: Any = self.tables[name]["raw"]  # nested lists, one level per index

        def at(i: int, j: int) -> int:
            v: Any = raw[i][j]
            return int(v[it[0]] if it else v)

        return w[0] * at(ie, ic) + w[1] * at(ie, ic + 1) + w[2] * at(ie + 1, ic) + w[3] * at(ie + 1, ic + 1)

    def _corner(self, name: str, ie: int, ic: int, w: tuple[int, int, int, int], *it: int) -> int:
        """Twin of <name>_at: the bilinear over the cell's corners, rounded once to the internal format."""
        shift = self.tables[name]["corner_shift"]
        total = self._corner_sum(name, ie, ic, w, *it)
        v = shr_rnd(total, shift) if shift > 0 else total * (1 << -shift)
        return sat(v, fixed.INT32_MIN, fixed.INT32_MAX)

    def interp_cell(self, gamma_e0: int, dgamma_c: int) -> Cell:
        """Twin of clutch_interp_cell."""
        c = self.c
        ge = sat(gamma_e0, c["GE_MIN"], c["GE_MAX"])
        dg = sat(dgamma_c, c["DG_MIN"], c["DG_MAX"])
        ie, we = self._axis_pos(fixed.cf_gain(ge - c["GE_MIN"], c["GE_INV"], c["GE_INV_SHIFT"]), self.ne - 2)
        ic, wc = self._axis_pos(fixed.cf_gain(dg - c["DG_MIN"], c["DG_INV"], c["DG_INV_SHIFT"]), self.nc - 2)
        return Cell(ie, ic, we, wc, dg, fixed.cf_gain(ge, c["CF_RATIO"], c["CF_RATIO_SHIFT"]))

    def _safe_cell(self, cell: Cell) -> tuple[int, int, int, int]:
        return (min(cell.ie, self.ne - 2), min(cell.ic, self.nc - 2),
                sat(cell.we, 0, fixed.W_ONE), sat(cell.wc, 0, fixed.W_ONE))

    def _time_pos(self, k: int) -> tuple[int, int]:
        c = self.c
        kk = min(k, c["HORIZON_STEPS"])
        # One cell more than the tables have steps: [t_{N-1}, t_s) ends at the terminal state.
        return self._axis_pos(fixed.cf_gain(kk, c["T_STEP"], c["T_STEP_SHIFT"]), self.nt - 1)

    def interp_y10(self, cell: Cell) -> int:
        """Twin of clutch_interp_y10."""
        if self.layout == "separable":
            dg = sat(cell.dg, self.c["DG_MIN"], self.c["DG_MAX"])
            return shr_rnd(self.tables["s_y10"]["raw"][0] * dg, self.c["S_Y10_SHIFT"])
        ie, ic, we, wc = self._safe_cell(cell)
        return self._corner("y10", ie, ic, self._corner_weights(we, wc))

    def _along_t(self, name: str, ie: int, ic: int, w: tuple[int, int, int, int], it: int, wt: int,
                 end: int) -> int:
        """Bilinear at time samples it and it + 1, then linear in t; ``end`` (the value at t_s) stands for
        the sample past t_{N-1}."""
        lo = self._corner(name, ie, ic, w, it)
        up = self._corner(name, ie, ic, w, it + 1) if it + 1 < self.nt else end
        return fixed.cf_lerp(lo, up, wt)

    def interp_traj(self, cell: Cell, k: int, k_y: int | None = None) -> tuple[int, int]:
        """Twin of clutch_interp_traj (k_y None) and clutch_interp_traj_at: (Gamma_c* at k, y1* at k_y)."""
        c = self.c
        itc, wtc = self._time_pos(k)
        ity, wty = self._time_pos(k if k_y is None else k_y)
        gcf = sat(cell.gcf, c["GCF_MIN"], c["GCF_MAX"])
        if self.layout == "separable":
            dg = sat(cell.dg, c["DG_MIN"], c["DG_MAX"])
            sc, sy = self.tables["s_c"]["raw"], self.tables["s_y1"]["raw"]
            # past t_{N-1}, both shapes end at 0 at t_s
            s_c = fixed.cf_lerp(sc[itc], sc[itc + 1] if itc + 1 < self.nt else 0, wtc)
            s_y1 = fixed.cf_lerp(sy[ity], sy[ity + 1] if ity + 1 < self.nt else 0, wty)
            return gcf + shr_rnd(s_c * dg, c["S_C_SHIFT"]), shr_rnd(s_y1 * dg, c["S_Y1_SHIFT"])
        ie, ic, we, wc = self._safe_cell(cell)
        w = self._corner_weights(we, wc)
        return (self._along_t("gamma_c_opt", ie, ic, w, itc, wtc, gcf),
                self._along_t("y1_opt", ie, ic, w, ity, wty, 0))

    # ---------------------------------------------------------------- observer
    def observer_step(self, o: Observer, omega_bar: int, gamma_e_bar: int) -> None:
        """Twin of clutch_observer_step (updates o in place)."""
        c = self.c
        w = sat(o.omega_hat, c["SPEED_STATE_MIN"], c["SPEED_STATE_MAX"])
        g = sat(o.gamma_c_hat, c["TORQUE_STATE_MIN"], c["TORQUE_STATE_MAX"])
        e_w = sat(omega_bar, c["SPEED_STATE_MIN"], c["SPEED_STATE_MAX"]) - w
        e_g = sat(gamma_e_bar, c["TORQUE_STATE_MIN"], c["TORQUE_STATE_MAX"]) - g
        gain = fixed.cf_gain
        dw = gain(e_w, c["OBS_M11"], c["OBS_M11_SHIFT"]) + gain(e_g, c["OBS_M12"], c["OBS_M12_SHIFT"])
        dgc = gain(e_w, c["OBS_M21"], c["OBS_M21_SHIFT"]) + gain(e_g, c["OBS_M22"], c["OBS_M22_SHIFT"])
        o.omega_hat = sat(w + dw, c["SPEED_STATE_MIN"], c["SPEED_STATE_MAX"])
        o.gamma_c_hat = sat(g + dgc, c["TORQUE_STATE_MIN"], c["TORQUE_STATE_MAX"])

    # --------------------------------------------------------------- predictor
    def delay_init(self) -> Delay:
        """Twin of clutch_delay_init."""
        return Delay([0] * max(self.delay_steps, 1), 0)

    def delay_push(self, d: Delay, raw: int) -> int:
        """Twin of clutch_delay_push."""
        n = max(self.delay_steps, 1)
        if self.delay_steps == 0:
            d.head = 0
            d.line[0] = raw
            return raw
        h = d.head if d.head < n else 0
        oldest = d.line[h]
        d.line[h] = raw
        h += 1
        d.head = h if h < n else 0
        return oldest

    def predict(self, o: Observer, gamma_e_bar_delayed: int) -> int:
        """Twin of clutch_predict."""
        c = self.c
        w = sat(o.omega_hat, c["SPEED_STATE_MIN"], c["SPEED_STATE_MAX"])
        g = sat(o.gamma_c_hat, c["TORQUE_STATE_MIN"], c["TORQUE_STATE_MAX"])
        e = sat(gamma_e_bar_delayed, c["TORQUE_STATE_MIN"], c["TORQUE_STATE_MAX"]) - g
        dw = fixed.cf_gain(e, c["PRED_GAIN"], c["PRED_GAIN_SHIFT"])
        return sat(w + dw, c["SPEED_STATE_MIN"], c["SPEED_STATE_MAX"])

    # -------------------------------------------------------------- stabiliser
    def stab(self, y1: int, y1_ref: int) -> int:
        """Twin of clutch_stab."""
        c = self.c
        e = sat(y1, c["SLIP_MIN"], c["SLIP_MAX"]) - sat(y1_ref, c["SLIP_MIN"], c["SLIP_MAX"])
        return sat(fixed.cf_gain(e, c["STAB_KP"], c["STAB_KP_SHIFT"]), -c["STAB_LIMIT"], c["STAB_LIMIT"])

    # -------------------------------------------------------------- supervisor
    def ctrl_init(self) -> Ctrl:
        """Twin of clutch_ctrl_init."""
        c = self.c
        fric = Friction()
        self.fr.reset(fric, 0)
        tdc = c["STRATEGY_TDC"]
        return Ctrl(obs=Observer(), delay=self.delay_init(), cell=Cell(), k_corr=c["KCORR_ONE"],
                    phase=Phase.IDLE, can_counter=c["CAN_COUNTER_NONE"], fric=fric, gearbox=[0] * self.rate_n,
                    strategy=tdc if c["STRATEGY"] == tdc else c["STRATEGY_PAPER"])

    @staticmethod
    def ctrl_abort(s: Ctrl) -> None:
        """Twin of clutch_ctrl_abort."""
        s.phase = Phase.ABORTED

    def can_timed_out(self, s: Ctrl) -> bool:
        """Twin of can_timed_out."""
        return bool(s.can_age >= self.c["CAN_TIMEOUT_STEPS"])

    def frames_moved(self, s: Ctrl, counter_raw: int) -> int:
        """Twin of frames_moved: frames since the last fresh one, modulo 16."""
        mask = self.c["CAN_COUNTER_MASK"]
        return ((counter_raw & 0xFF & mask) + mask + 1 - (s.can_counter & mask)) & mask

    def can_receive(self, s: Ctrl, counter_raw: int, speed_raw: int, torque_raw: int) -> None:
        """Twin of can_receive: take the frame when the alive counter moved, else age the held one."""
        mask = self.c["CAN_COUNTER_MASK"]
        counter = (counter_raw & 0xFF) & mask
        moved = self.frames_moved(s, counter_raw)
        first = s.can_counter > mask
        if first or moved != 0:
            lost = (0 if first else moved - 1) + s.can_lost
            s.can_lost = min(lost, 0xFFFF)
            s.can_counter = counter
            s.can_speed, s.can_torque = speed_raw, torque_raw
            s.can_age = 0
        else:
            s.can_age = min(s.can_age + 1, 0xFFFF)

    def launch_lookup(self, pedal: int, key: str) -> int:
        """Twin of launch_lookup over the 'engine' or 'clutch' table of the calibration."""
        p, y = self.cal["launch_pedal"], self.cal[f"launch_{key}"]
        n = len(p)
        i = max([j for j in range(1, n) if pedal >= p[j]], default=0)
        j = min(i + 1, n - 1)
        w = 0
        if j > i and pedal >= p[i]:
            w = fixed.cf_udiv_sat((pedal - p[i]) << 15, p[j] - p[i], 15)
        return sat(fixed.cf_lerp(y[i], y[j], w), 0, self.c["ENGINE_CMD_MAX"])

    @staticmethod
    def toward(x: int, target: int, step: int) -> int:
        """Twin of toward (rate limit)."""
        if x < target:
            return x + step if target - x > step else target
        return x - step if x - target > step else target

    def k_corr_of(self, cmd: int, est: int) -> int:
        """Twin of k_corr_of."""
        c = self.c
        if est <= 0:
            return c["KCORR_MAX"]
        k, rem = 0, cmd * 16384
        for bit in range(16):
            part = est << (15 - bit)
            if part <= rem:
                rem -= part
                k |= 0x8000 >> bit
        return sat(k, c["KCORR_MIN"], c["KCORR_MAX"])

    # -------------------------------------------------------------- phases
    def _locked(self, s: Ctrl, pedal: int, y1_fric: int = 0) -> None:
        c = self.c
        if self.tdc.gentle_close(s, pedal, y1_fric):
            return
        s.gentle = 0
        s.phase = Phase.LOCKED
        s.clutch_cmd = self.toward(s.clutch_cmd, c["CLAMP_TORQUE"], c["CLOSE_STEP"])
        request = self.launch_lookup(pedal, "engine") if pedal >= c["PEDAL_ON"] else 0
        s.engine_cmd = self.toward(s.engine_cmd, request, c["CLUTCH_STEP"])

    def _fallback(self, s: Ctrl, pedal: int, y1: int, omega_pred: int) -> None:
        c = self.c
        gamma_e = self.launch_lookup(pedal, "engine")
        timed_out = self.can_timed_out(s)
        s.phase = Phase.FALLBACK
        s.engine_cmd = gamma_e
        if y1 <= c["LOCK_SLIP"] and not timed_out:
            self._locked(s, pedal, y1)
        elif timed_out or omega_pred < c["STALL_GUARD"]:
            target = fixed.cf_gain(gamma_e, c["FALLBACK_RATIO"], c["FALLBACK_RATIO_SHIFT"])
            s.clutch_cmd = self.toward(s.clutch_cmd, target, c["CLUTCH_STEP"])
        elif omega_pred > c["STALL_GUARD"] + c["STALL_MARGIN"]:
            s.clutch_cmd = self.toward(s.clutch_cmd, c["CLAMP_TORQUE"], c["FALLBACK_STEP"])

    def _open_loop(self, s: Ctrl, pedal: int, y1_paper: int, y1_fric: int, omega_pred: int) -> None:
        c = self.c
        gamma_e = self.launch_lookup(pedal, "engine")
        target = self.launch_lookup(pedal, "clutch")
        tdc = self.tdc.is_tdc(s)
        y1 = y1_fric if tdc else y1_paper
        gamma_c_hat = self.tdc.fric_torque(s) if tdc else sat(s.obs.gamma_c_hat, c["TORQUE_STATE_MIN"],
                                                           c["TORQUE_STATE_MAX"])
        dg = gamma_c_hat - fixed.cf_gain(gamma_e, c["CF_RATIO"], c["CF_RATIO_SHIFT"])
        s.phase = Phase.OPEN_LOOP
        s.engine_cmd = gamma_e
        s.clutch_cmd = self.toward(s.clutch_cmd, target, c["CLUTCH_STEP"])
        s.k = min(s.k + 1, 0xFFFF)
        if y1 <= c["LOCK_SLIP"]:
            self._locked(s, pedal, y1_fric)
        elif omega_pred < c["STALL_GUARD"] or s.k > c["OPEN_LOOP_TIMEOUT"]:
            self._fallback(s, pedal, y1, omega_pred)
        elif dg >= (1 if tdc else c["ACT_DG_MIN"]):  # the TDC strategy: any excess, its cell clamped
            cell = self.interp_cell(gamma_e, dg)
            if (2 * y1 - s.y1_last if tdc else y1) <= self.interp_y10(cell):  # y1_at_t0
                s.cell = cell
                s.gamma_e0 = gamma_e
                s.k_corr = self.tdc.k_corr_inv(self.tdc.fric_f(s)) if tdc else self.k_corr_of(s.clutch_cmd, gamma_c_hat)
                s.k = 0
                s.phase = Phase.OPTIMAL
                s.gentle = 1 if tdc else 0
                s.gentle_k = 0

    def _optimal(self, s: Ctrl, pedal: int, y1_paper: int, y1_fric: int, omega_pred: int) -> None:
        c = self.c
        tdc = self.tdc.is_tdc(s)
        y1 = y1_fric if tdc else y1_paper
        if s.k >= c["HORIZON_STEPS"]:
            self._locked(s, pedal, y1_fric)
            return
        if omega_pred < c["STALL_GUARD"]:
            self._fallback(s, pedal, y1, omega_pred)
            return
        if tdc:
            gamma_c_ref, y1_ref = self.interp_traj(s.cell, (s.k + c["LAG_STEPS"]) & 0xFFFF, s.k)
        else:
            gamma_c_ref, y1_ref = self.interp_traj(s.cell, s.k)
        k_corr = sat(s.k_corr, c["KCORR_MIN"], c["KCORR_MAX"])
        cmd = shr_rnd(k_corr * gamma_c_ref, 14) + self.stab(y1, y1_ref)
        s.clutch_cmd = sat(cmd, 0, c["CLAMP_TORQUE"])
        s.engine_cmd = sat(s.gamma_e0, 0, c["ENGINE_CMD_MAX"])
        s.slip_ref = y1_ref
        s.k = (s.k + 1) & 0xFFFF

    def _idle(self, s: Ctrl, pedal: int, y1: int, y1_fric: int, omega_pred: int) -> None:
        c = self.c
        if pedal >= c["PEDAL_ON"]:
            s.k = 0
            if self.can_timed_out(s):
                self._fallback(s, pedal, y1, omega_pred)
            else:
                self._open_loop(s, pedal, y1, y1_fric, omega_pred)
        else:
            s.phase = Phase.IDLE
            s.engine_cmd = 0
            s.clutch_cmd = self.toward(s.clutch_cmd, 0, c["CLUTCH_STEP"])

    def _aborted(self, s: Ctrl) -> None:
        s.phase = Phase.ABORTED
        s.engine_cmd = 0
        s.clutch_cmd = self.toward(s.clutch_cmd, 0, self.c["ABORT_STEP"])

    def request_active(self, phase: int, pedal: int) -> int:
        """Twin of request_active: 1 when engine_torque_cmd is a request."""
        if phase in (Phase.IDLE, Phase.ABORTED):
            return 0
        return 0 if phase == Phase.LOCKED and pedal < self.c["PEDAL_ON"] else 1

    def _input(self, name: str, raw: int) -> int:
        sg = self.sig[name]
        return sat(raw, sg["raw_min"], sg["raw_max"])

    def _output(self, name: str, x: int, shift: int) -> int:
        sg = self.sig[name]
        return sat(shr_rnd(x, shift), sg["raw_min"], sg["raw_max"])

    def ctrl_step(self, s: Ctrl, inp: dict[str, int]) -> dict[str, int]:
        """Twin of clutch_ctrl_step: raw inputs to raw outputs, updating s."""
        c = self.c
        pedal = self._input("pedal", inp["pedal"])
        omega_g = self._input("gearbox_speed", inp["gearbox_speed"]) * c["IN_SPEED_SCALE"]
        open_idle = s.phase == Phase.IDLE and s.clutch_cmd == 0
        if open_idle:
            s.strategy = c["STRATEGY_TDC"] if c["STRATEGY"] == c["STRATEGY_TDC"] else c["STRATEGY_PAPER"]
        if self.tdc.is_tdc(s):
            self.tdc.period(s, inp, open_idle)
        self.can_receive(s, inp["engine_frame_counter"], inp["engine_speed_can"], inp["engine_torque_can"])
        omega_bar = self._input("engine_speed_can", s.can_speed) * c["IN_SPEED_SCALE"]
        gamma_e_raw = self._input("engine_torque_can", s.can_torque)
        gamma_e_bar = self.delay_push(s.delay, gamma_e_raw) * c["IN_TORQUE_SCALE"]
        if open_idle:
            s.obs.omega_hat, s.obs.gamma_c_hat = omega_bar, 0
        if self.tdc.fric_phase(s):  # the paper's observer rests, held at the measurement and f_hat a_hat
            s.obs.omega_hat, s.obs.gamma_c_hat = omega_bar, self.tdc.fric_torque(s)
            omega_pred = sat(s.fric.omega_hat, c["SPEED_STATE_MIN"], c["SPEED_STATE_MAX"])
        else:
            self.observer_step(s.obs, omega_bar, gamma_e_bar)
            omega_pred = self.predict(s.obs, gamma_e_bar)
        y1 = omega_pred - omega_g
        y1_fric = sat(s.fric.omega_hat, c["SPEED_STATE_MIN"], c["SPEED_STATE_MAX"]) - omega_g if self.tdc.is_tdc(s) \
            else y1
        s.clutch_cmd = sat(s.clutch_cmd, 0, c["CLAMP_TORQUE"])
        s.engine_cmd = sat(s.engine_cmd, 0, c["ENGINE_CMD_MAX"])
        s.slip_ref = 0
        released = pedal < c["PEDAL_ON"]
        timed_out = self.can_timed_out(s)
        if s.phase == Phase.OPEN_LOOP:
            if released:
                self._idle(s, pedal, y1, y1_fric, omega_pred)
            elif timed_out:
                self._fallback(s, pedal, y1, omega_pred)
            else:
                self._open_loop(s, pedal, y1, y1_fric, omega_pred)
        elif s.phase == Phase.OPTIMAL:
            if timed_out:
                self._fallback(s, pedal, y1, omega_pred)
            else:
                self._optimal(s, pedal, y1, y1_fric, omega_pred)
        elif s.phase == Phase.LOCKED:
            self._locked(s, pedal, y1_fric)
        elif s.phase == Phase.FALLBACK:
            if released:
                self._idle(s, pedal, y1, y1_fric, omega_pred)
            else:
                self._fallback(s, pedal, y1, omega_pred)
        elif s.phase == Phase.ABORTED:
            self._aborted(s)
        else:
            self._idle(s, pedal, y1, y1_fric, omega_pred)
        s.y1_last = y1_fric
        s.torque_last = s.can_torque
        if self.tdc.fric_phase(s):
            omega_pred = sat(s.fric.omega_hat, c["SPEED_STATE_MIN"], c["SPEED_STATE_MAX"])
        ts, ss = c["OUT_TORQUE_SHIFT"], c["OUT_SPEED_SHIFT"]
        return {
            "clutch_torque_cmd": self._output("clutch_torque_cmd", s.clutch_cmd, ts),
            "engine_torque_cmd": self._output("engine_torque_cmd", s.engine_cmd, ts),
            "engine_speed_pred": self._output("engine_speed_pred", omega_pred, ss),
            "clutch_torque_est": self._output("clutch_torque_est", s.obs.gamma_c_hat, ts),
            "slip_ref": self._output("slip_ref", s.slip_ref, ss),
            "phase": int(s.phase),
            "engine_torque_request_active": self.request_active(s.phase, pedal),
            "can_frames_lost": s.can_lost,
        }
