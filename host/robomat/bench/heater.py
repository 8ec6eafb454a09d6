"""``robomat bench heater``: no false trips of the heater's safety checks (issue 10, item 5).

Runs K seeded nominal heat-hold-cool cycles (default 1,000) of the firmware's heater loop
(``rm_heater`` + ``rm_pid`` through cffi, sample -> PID -> update every 0.5 s) on the
plant (:class:`robomat.sim.plant.BeamPlant`, its ADC noise), with the spread of docs/heater.md:
ambient uniform in ``AMBIENT_RANGE_C`` (one room per beam of ``BEAM_N`` elements), heat
capacity and loss to the air log-normal per element (``HEAT_CAPACITY_SIGMA``,
``CONDUCTANCE_SIGMA``), setpoints uniform over the calibration range ``SETPOINT_RANGE_C``,
each element starting at a random moment so that its neighbours (the ribs couple them) are
at other phases. Each element of a beam is one cycle.

It counts the faults (a nominal run should trip none) and, for every check, the worst
nominal value against its threshold, computed from the firmware's own state after each
update (the duty average and reading of the power check, the ADC code of the stuck check,
the watch's demanded temperature): how close the worst of K nominal runs came to a trip.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

import numpy as np

from ..firmware import thermal
from ..sim.plant import BeamPlant, PlantParams
from . import common

NAME = "heater"
HELP = "no false trips of the heater safety over nominal heat-hold-cool cycles (margins)"

DT_S = 0.5
DT_US = 500_000
BEAM_N = 50                      # elements per simulated beam (one room, one ambient)
AMBIENT_RANGE_C = (18.0, 26.0)   # the rooms (and foam) the beam is specified for
HEAT_CAPACITY_SIGMA = 0.10       # log-normal, per element
CONDUCTANCE_SIGMA = 0.05         # log-normal, per element (casing, its contact with the table)
SETPOINT_RANGE_C = (25.0, 60.0)  # the calibration's setpoints (docs/plant.md)
START_SPREAD_S = 120.0           # setpoint at a random moment in the first two minutes
HEAT_HOLD_S = 1500.0             # heat up and hold
COOL_S = 900.0                   # then off
DEFAULT_CYCLES = 1000
QUICK_CYCLES = 20


def register(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--beam", type=common.positive_int, default=BEAM_N,
                        help=f"elements per simulated beam (default {BEAM_N})")


def _thresholds(cfg: Any) -> dict[str, float]:
    return {
        "maxtemp_c": cfg.maxtemp_c_q8 / 256,
        "watch_increase_c": cfg.watch_increase_c_q8 / 256,
        "watch_period_s": cfg.watch_period_us / 1e6,
        "hysteresis_c": cfg.hysteresis_c_q8 / 256,
        "runaway_period_s": cfg.runaway_period_us / 1e6,
        "ambient_estimate_c": cfg.ambient_c_q8 / 256,
        "r_th_c_per_w": cfg.r_th_c_per_w_q8 / 256,
        "full_power_w": cfg.full_power_w_q8 / 256,
        "power_margin": cfg.power_margin_q8 / 256,
        "power_s": cfg.power_us / 1e6,
        "stuck_duty_w": cfg.stuck_duty_q15 / 32768 * cfg.full_power_w_q8 / 256,
        "stuck_s": cfg.stuck_us / 1e6,
        "heat_tau_s": float(cfg.heat_tau_s),
    }


def _run_length(reset: np.ndarray) -> np.ndarray:
    """Updates since the last True of ``reset`` along axis 1 (0 where reset is True)."""
    k = np.arange(reset.shape[1])
    last = np.maximum.accumulate(np.where(reset, k, 0), axis=1)
    return k - last


def _power_ratio(avg_q23: np.ndarray, temp_q8: np.ndarray, temp_avg_q16: np.ndarray,
                 cfg: Any) -> np.ndarray:
    """What the power check compares, as the margin a trip would need: the rise the
    averaged power would account for (r_th P) over the reading's steady rise above the
    ambient estimate plus its heat-capacity credit, in the firmware's integer steps
    (rm_heater_power_implausible)."""
    power_w_q8 = ((avg_q23 >> 8) * int(cfg.full_power_w_q8)) >> 15
    rise_c_q8 = (power_w_q8 * int(cfg.r_th_c_per_w_q8)) >> 8
    avg_c_q8 = temp_avg_q16 >> 8
    credit_c_q8 = np.minimum((np.maximum(temp_q8 - avg_c_q8, 0) * int(cfg.heat_tau_s)) >> 5,
                             32767)
    over_c_q8 = avg_c_q8 - int(cfg.ambient_c_q8) + credit_c_q8
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = np.where(over_c_q8 > 0, rise_c_q8 / np.maximum(over_c_q8, 1),
                         np.where(rise_c_q8 > 0, np.inf, 0.0))
    return ratio


def _beam(n: int, seed: int, rng: np.random.Generator, cfg: Any) -> list[dict[str, Any]]:
    """One beam of n elements, each running one heat-hold-cool cycle; per-element worsts."""
    ambient_c = float(rng.uniform(*AMBIENT_RANGE_C))
    params = PlantParams(ambient_c=ambient_c, heat_capacity_sigma=HEAT_CAPACITY_SIGMA,
                         ambient_conductance_sigma=CONDUCTANCE_SIGMA)
    plant = BeamPlant(n, seed=seed, params=params)
    setpoint_c = rng.uniform(*SETPOINT_RANGE_C, n)
    start_s = rng.uniform(0.0, START_SPREAD_S, n)
    _, lib = thermal._lib()
    heaters = [thermal.HeaterSafety(0, cfg).struct for _ in range(n)]
    pids = [thermal.Pid().struct for _ in range(n)]
    steps = int(round((START_SPREAD_S + HEAT_HOLD_S + COOL_S) / DT_S))
    on_k = np.round(start_s / DT_S).astype(int)
    off_k = on_k + int(round(HEAT_HOLD_S / DT_S))
    sp_q8 = [int(round(t * 256)) for t in setpoint_c]
    shape = (n, steps)
    temp = np.zeros(shape, np.int64)
    target = np.zeros(shape, np.int64)
    avg = np.zeros(shape, np.int64)
    temp_avg = np.zeros(shape, np.int64)
    duty = np.zeros(shape, np.int64)
    code = np.zeros(shape, np.int64)
    tr = np.zeros(shape, np.int8)
    armed = np.zeros(shape, bool)
    watch_temp = np.zeros(shape, np.int64)
    watch_deadline = np.zeros(shape, np.int64)
    fault = np.zeros(n, np.int64)
    true_max = np.full(n, -np.inf)
    applied = np.zeros(n, np.int64)
    set_target, sample, pid_update = lib.rm_heater_set_target, lib.rm_heater_sample, \
        lib.rm_pid_update
    update, tick = lib.rm_heater_update, lib.rm_heater_pwm_tick
    for k in range(steps):
        now = (k + 1) * DT_US
        codes = plant.adc_counts().tolist()
        for i in range(n):
            h = heaters[i]
            if k == on_k[i]:
                set_target(h, sp_q8[i], now)
            elif k == off_k[i]:
                set_target(h, 0, now)
            sample(h, codes[i], now)
            d = update(h, pid_update(pids[i], h.target_c_q8, h.temp_c_q8), now)
            applied[i] = tick(h, now)
            temp[i, k] = h.temp_c_q8
            target[i, k] = h.target_c_q8
            avg[i, k] = h.duty_avg_q23
            temp_avg[i, k] = h.temp_avg_c_q16
            duty[i, k] = d
            tr[i, k] = h.tr_state
            armed[i, k] = h.watch_armed
            watch_temp[i, k] = h.watch_temp_c_q8
            watch_deadline[i, k] = h.watch_deadline_us
            if h.fault and not fault[i]:
                fault[i] = h.fault
        code[:, k] = codes
        plant.step(DT_S, applied)
        np.maximum(true_max, plant.temperatures_c, out=true_max)
    return _worsts(cfg, plant, setpoint_c, start_s, ambient_c, temp, target, avg, temp_avg,
                   duty, code,
                   tr, armed, watch_temp, watch_deadline, fault, true_max, steps)


def _worsts(cfg: Any, plant: BeamPlant, setpoint_c: np.ndarray, start_s: np.ndarray,
            ambient_c: float, temp: np.ndarray, target: np.ndarray, avg: np.ndarray,
            temp_avg: np.ndarray, duty: np.ndarray, code: np.ndarray, tr: np.ndarray,
            armed: np.ndarray,
            watch_temp: np.ndarray, watch_deadline: np.ndarray, fault: np.ndarray,
            true_max: np.ndarray, steps: int) -> list[dict[str, Any]]:
    n = temp.shape[0]
    power_window = int(round(cfg.power_us / DT_US))
    # power: where the check looks (reading at or above target - hysteresis, target on)
    in_band = (target > 0) & (temp >= target - int(cfg.hysteresis_c_q8))
    ratio = np.where(in_band, _power_ratio(avg, temp, temp_avg, cfg), 0.0)
    sustained = np.lib.stride_tricks.sliding_window_view(ratio, power_window, axis=1).min(
        axis=2)
    margin = cfg.power_margin_q8 / 256
    excess_run = _run_length(~(ratio > margin)) * DT_S
    # stuck: the firmware's timer re-arms on a code change (at the sample) or a light duty
    changed = np.ones_like(code, bool)
    changed[:, 1:] = code[:, 1:] != code[:, :-1]
    hard = duty >= int(cfg.stuck_duty_q15)
    stuck_run = np.where(hard, _run_length(changed | ~hard), 0) * DT_S
    # runaway: time in the stable state below target - hysteresis
    low = (tr == 2) & (temp < target - int(cfg.hysteresis_c_q8))
    runaway_run = np.where(low, _run_length(~low) + 1, 0) * DT_S
    # watch: at each expiry of an armed period, the reading minus the demanded temperature
    now_us = (np.arange(steps) + 1) * DT_US
    expired = np.zeros_like(armed)
    expired[:, 1:] = armed[:, :-1] & (now_us[1:] >= watch_deadline[:, :-1])
    slack = np.where(expired[:, 1:], temp[:, 1:] - watch_temp[:, :-1], np.iinfo(np.int64).max)
    reached = (temp >= target - 256) & (target > 0)
    records = []
    for i in range(n):
        worst_slack = int(slack[i].min())
        records.append({
            "setpoint_c": common.rounded(float(setpoint_c[i]), 5),
            "ambient_c": common.rounded(ambient_c, 5),
            "heat_capacity_j_per_k": common.rounded(
                plant.params.heat_capacity_j_per_k * plant.build.heat_capacity_factor[i], 5),
            "ambient_conductance_w_per_k": common.rounded(
                plant.params.ambient_conductance_w_per_k
                * plant.build.ambient_conductance_factor[i], 5),
            "start_s": common.rounded(float(start_s[i]), 4),
            "reached": bool(reached[i].any()),
            "fault": int(fault[i]),
            "max_reading_c": float(temp[i].max()) / 256,
            "max_true_c": common.rounded(float(true_max[i]), 5),
            "power_ratio_sustained": common.rounded(float(sustained[i].max()), 5),
            "power_ratio_peak": common.rounded(float(ratio[i][np.isfinite(ratio[i])].max()), 5),
            "power_excess_s": float(excess_run[i].max()),
            "stuck_s": float(stuck_run[i].max()),
            "runaway_low_s": float(runaway_run[i].max()),
            "watch_slack_c": None if worst_slack == np.iinfo(np.int64).max
            else worst_slack / 256,
        })
    return records


def _summary(records: list[dict[str, Any]], th: dict[str, float]) -> list[dict[str, Any]]:
    """One row per threshold: the worst nominal value and the margin to a trip."""
    def worst(key: str, fn: Any = max) -> float:
        values = [r[key] for r in records if r[key] is not None]
        return float(fn(values)) if values else float("nan")

    rows = [
        ("MAXTEMP", "reading", f"{th['maxtemp_c']:.0f} C", worst("max_reading_c"),
         th["maxtemp_c"], "C", "highest reading"),
        ("WATCH", "rise per period - demanded", f"+{th['watch_increase_c']:.0f} C in "
         f"{th['watch_period_s']:.0f} s", worst("watch_slack_c", min), 0.0, "C",
         "least slack at an expiry"),
        ("RUNAWAY", f"time below target - {th['hysteresis_c']:.0f} C (stable)",
         f"{th['runaway_period_s']:.0f} s", worst("runaway_low_s"), th["runaway_period_s"], "s",
         "longest"),
        ("HEATER_POWER", "power ratio sustained over power_s", f"x {th['power_margin']:.2f}",
         worst("power_ratio_sustained"), th["power_margin"], "x", "highest"),
        ("HEATER_POWER", "time above the margin", f"{th['power_s']:.0f} s",
         worst("power_excess_s"), th["power_s"], "s", "longest"),
        ("SENSOR_STUCK", f"code unchanged at >= {th['stuck_duty_w']:.2f} W",
         f"{th['stuck_s']:.0f} s", worst("stuck_s"), th["stuck_s"], "s", "longest"),
    ]
    out = []
    for check, what, threshold, value, limit, unit, kind in rows:
        if check == "WATCH":
            margin = value  # slack itself: how far above the demand the worst period ended
        else:
            margin = limit - value
        out.append({"check": check, "quantity": what, "threshold": threshold, "worst": value,
                    "limit": limit, "unit": unit, "worst_is": kind, "margin": margin,
                    "use": (value / limit) if check != "WATCH" and limit else None})
    return out


def run(args: argparse.Namespace) -> int:
    if args.seed < 0:
        raise ValueError(f"--seed must be >= 0, got {args.seed}")
    cycles = args.trials if args.trials is not None else (QUICK_CYCLES if args.quick
                                                          else DEFAULT_CYCLES)
    beam_n = min(args.beam, cycles)
    cfg = thermal.HeaterSafety.default_config()
    th = _thresholds(cfg)
    rng = np.random.default_rng(args.seed)
    progress = common.Progress(cycles, "bench heater")
    records: list[dict[str, Any]] = []
    beam = 0
    while len(records) < cycles:
        n = min(beam_n, cycles - len(records))
        recs = _beam(n, args.seed * 100_003 + beam, rng, cfg)
        for r in recs:
            r["beam"] = beam
        records.extend(recs)
        beam += 1
        trips = sum(1 for r in records if r["fault"])
        progress.step(f"{trips} trips", count=n)
    summary = _summary(records, th)
    trips = [r for r in records if r["fault"]]
    by_code: dict[str, int] = {}
    for r in trips:
        name = thermal.HeaterFault(r["fault"]).name
        by_code[name] = by_code.get(name, 0) + 1
    reached = sum(1 for r in records if r["reached"])
    lines = [
        f"{len(records)} nominal heat-hold-cool cycles ({beam} beams of up to {beam_n} "
        f"elements; setpoints {SETPOINT_RANGE_C[0]:.0f}-{SETPOINT_RANGE_C[1]:.0f} C, ambient "
        f"{AMBIENT_RANGE_C[0]:.0f}-{AMBIENT_RANGE_C[1]:.0f} C, C and G log-normal "
        f"{HEAT_CAPACITY_SIGMA:.2f} / {CONDUCTANCE_SIGMA:.2f}, ADC noise "
        f"{PlantParams().adc_noise_counts:.0f} counts): {len(trips)} trips"
        + (f" ({', '.join(f'{k} {v}' for k, v in sorted(by_code.items()))})" if trips else "")
        + f"; {reached} reached their setpoint within 1 C.",
        "",
        common.format_table(
            ["check", "quantity", "threshold", "worst nominal", "margin", "use"],
            [[s["check"], s["quantity"], s["threshold"],
              f"{s['worst']:.3g} {s['unit']}", f"{s['margin']:.3g} {s['unit']}",
              "-" if s["use"] is None else f"{100 * s['use']:.0f} %"] for s in summary]),
    ]
    table = "\n".join(lines)
    print(table)
    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)
    (out / "heater.md").write_text(f"    robomat bench heater{' --quick' if args.quick else ''}"
                                   f"{'' if args.trials is None else f' --trials {cycles}'}"
                                   f" --seed {args.seed}\n\n{table}\n")
    common.write_json(out / "heater.json", {
        "thresholds": th,
        "spread": {"ambient_range_c": AMBIENT_RANGE_C, "heat_capacity_sigma":
                   HEAT_CAPACITY_SIGMA, "ambient_conductance_sigma": CONDUCTANCE_SIGMA,
                   "setpoint_range_c": SETPOINT_RANGE_C, "beam_n": beam_n,
                   "adc_noise_counts": PlantParams().adc_noise_counts,
                   "heat_hold_s": HEAT_HOLD_S, "cool_s": COOL_S, "start_spread_s":
                   START_SPREAD_S},
        "cycles": len(records), "trips": len(trips), "trips_by_fault": by_code,
        "reached": reached, "summary": summary, "environment": common.environment(),
        "seed": args.seed, "quick": bool(args.quick), "trials": records})
    _plot(out / "heater.png", records, summary, th)
    print(f"\nresults in {out}/heater.md, heater.json and heater.png")
    return 0


def _plot(path: Path, records: list[dict[str, Any]], summary: list[dict[str, Any]],
          th: dict[str, float]) -> None:
    plt = common.pyplot()
    fig, (ax0, ax1) = plt.subplots(1, 2, figsize=(11, 4.2))
    uses = [(f"{s['check']}\n{s['quantity'][:28]}", s["use"]) for s in summary
            if s["use"] is not None]
    ax0.barh([u[0] for u in uses], [100 * u[1] for u in uses], color="tab:blue")
    ax0.axvline(100, color="tab:red", lw=1.5, label="trip")
    ax0.set_xlabel("worst nominal run, % of its threshold")
    ax0.tick_params(axis="y", labelsize=7)
    ax0.legend(loc="lower right")
    ax0.set_title(f"{len(records)} nominal cycles")
    sp = np.array([r["setpoint_c"] for r in records])
    pr = np.array([r["power_ratio_sustained"] for r in records])
    ax1.scatter(sp, pr, s=6, alpha=0.6, label="each cycle: worst sustained ratio")
    ax1.axhline(th["power_margin"], color="tab:red", lw=1.5,
                label=f"power_margin {th['power_margin']:.2f}")
    ax1.set_xlabel("setpoint [C]")
    ax1.set_ylabel("r_th P / (T - ambient estimate)")
    ax1.set_title("power plausibility: nominal runs vs margin")
    ax1.legend(loc="upper right", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
