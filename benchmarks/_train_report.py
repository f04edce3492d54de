"""Tables, verdicts and the RESULTS.md section of benchmarks/train_throughput.py."""

from __future__ import annotations

import math

from _train_flops import analytic_update_flops
from _train_workers import SB3_WARMUP

SECTION_BEGIN = "<!-- train_throughput:begin (written by benchmarks/train_throughput.py --record) -->"
SECTION_END = "<!-- train_throughput:end -->"

TARGETS = {"floor": 0.95, "sb3": 2.0, "rejax": 1.5}  # the goals: ours / X at TARGET_RUNS runs


TARGET_RUNS = 4


def _get(d: dict | None, *path):
    """Nested lookup that yields None on any missing level or on an error record."""
    for key in path:
        if not isinstance(d, dict) or "error" in d or key not in d:
            return None
        d = d[key]
    return d


def _num(x, digits: int = 0) -> str:
    """A number with thousands separators, or an em dash."""
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "—"
    return f"{x:,.{digits}f}"


def _ratio(a, b) -> str:
    """a / b as '1.23x', or an em dash."""
    if a is None or b is None or b == 0:
        return "—"
    return f"{a / b:.2f}x"


def analytic(results: dict) -> dict:
    """The analytic FLOP count the peak worker made from the real sizes (the paper's sizes if it failed)."""
    return _get(results.get("peak"), "analytic") or analytic_update_flops(46, 2, (256, 256), 256)


def rows(results: dict) -> list[dict]:
    """One dict per run count with every number the tables show."""
    peak = results.get("peak", {})
    flops = analytic(results)
    update_flops = _get(peak, "xla_update_flops") or flops["update_flops"]
    step_flops = update_flops + (_get(peak, "xla_act_flops") or flops["act_flops"]) + (
        _get(peak, "xla_env_step_flops") or 0.0)
    peak_gflops = _get(peak, "matmul_large", "gflops")
    out = []
    for runs in results["args"]["runs"]:
        j = results["jax"].get(str(runs), {})
        rj = results["rejax"].get(str(runs))
        sb = results["sb3"].get(str(runs))
        ours, floor = _get(j, "ours", "per_s"), _get(j, "floor", "per_s")
        row = {"runs": runs, "ours": ours, "floor": floor, "sb3": _get(sb, "per_s"),
               "rejax": _get(rj, "rejax", "per_s"),
               "ours_median": _get(j, "ours", "per_s_median"), "floor_median": _get(j, "floor", "per_s_median"),
               "rejax_median": _get(rj, "rejax", "per_s_median"), "sb3_median": _get(sb, "per_s_median"),
               "ours_gflops": ours * step_flops / 1e9 if ours else None,
               "floor_gflops": floor * update_flops / 1e9 if floor else None, "peak_gflops": peak_gflops,
               "sb3_gflops": _get(sb, "per_s") * update_flops / 1e9 if _get(sb, "per_s") else None,
               "rejax_gflops": _get(rj, "rejax", "per_s") * update_flops / 1e9 if _get(rj, "rejax", "per_s") else None,
               "sb3_trials": _get(sb, "thread_trials"),
               "sb3_per_process": [q.get("per_s") for q in (_get(sb, "per_process") or [])],
               "ours_compile": _get(j, "ours_compile_s"), "floor_compile": _get(j, "floor_compile_s"),
               "rejax_compile": _get(rj, "compile_s"), "jax_rss": _get(j, "peak_rss_mb"),
               "rejax_rss": _get(rj, "peak_rss_mb"), "sb3_rss": _get(sb, "peak_rss_mb_max"),
               "sb3_procs": _get(sb, "processes_run"), "sb3_threads": _get(sb, "threads"),
               "ours_temp": _get(j, "ours_xla_memory", "temp_size_in_bytes"),
               "rejax_temp": _get(rj, "xla_memory", "temp_size_in_bytes"),
               "buffer_bytes": _get(j, "buffer_bytes"), "column_bytes": _get(j, "largest_buffer_column_bytes"),
               "act_env_s": _get(j, "pieces", "act_env", "seconds"), "buffer_s": _get(j, "pieces", "buffer", "seconds"),
               "errors": {k: v["error"] for k, v in (("ours/floor", j), ("rejax", rj), ("SB3", sb))
                          if isinstance(v, dict) and "error" in v}}
        out.append(row)
    return out


def verdicts(table: list[dict]) -> list[str]:
    """The issue's targets at TARGET_RUNS runs, each MET / MISSED / not measured."""
    row = next((r for r in table if r["runs"] == TARGET_RUNS), None)
    lines = []
    for name, label in (("floor", "the floor"), ("sb3", "SB3"), ("rejax", "rejax")):
        want = TARGETS[name]
        if row is None or row["ours"] is None or row[name] is None:
            lines.append(f"ours >= {want:g}x {label} at {TARGET_RUNS} runs: not measured")
            continue
        ratio = row["ours"] / row[name]
        lines.append(f"ours >= {want:g}x {label} at {TARGET_RUNS} runs: {'MET' if ratio >= want else 'MISSED'} "
                     f"({ratio:.3f}x)")
    return lines


def diagnosis(table: list[dict]) -> list[str]:
    """Measured explanations of each floor gap: XLA temporaries that hold a buffer copy, and the pieces."""
    notes = []
    for r in table:
        if r["ours"] is None or r["floor"] is None:
            continue
        ms_ours, ms_floor = r["runs"] / r["ours"] * 1e3, r["runs"] / r["floor"] * 1e3
        parts = [f"{r['runs']} runs: ours {ms_ours:.1f} ms per vmapped step vs floor {ms_floor:.1f} ms"]
        if r["act_env_s"] and r["buffer_s"]:
            act_env, buf = min(r["act_env_s"]) * 1e3, min(r["buffer_s"]) * 1e3
            parts.append(f"policy + env alone {act_env:.2f} ms, buffer add + sample alone {buf:.2f} ms, "
                         f"so floor + pieces = {ms_floor + act_env + buf:.1f} ms")
        if r["ours_temp"] is not None and r["column_bytes"]:
            copied = r["ours_temp"] >= 0.5 * r["column_bytes"]
            parts.append(f"XLA temporaries of the chunk {r['ours_temp'] / 2**20:.1f} MiB vs the largest buffer "
                         f"column {r['column_bytes'] / 2**20:.1f} MiB"
                         + (" -> the chunk keeps a copy of a replay-buffer column per step" if copied else ""))
        notes.append("; ".join(parts))
    return notes


def format_tables(results: dict) -> str:
    """The Markdown tables: throughput and ratios, then costs."""
    table = rows(results)
    lines = ["| runs | ours steps/s | floor updates/s | SB3 steps/s | rejax steps/s | ours / floor | ours / SB3 "
             "| ours / rejax |", "|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for r in table:
        lines.append(f"| {r['runs']} | {_num(r['ours'], 1)} | {_num(r['floor'], 1)} | {_num(r['sb3'], 1)} | "
                     f"{_num(r['rejax'], 1)} | {_ratio(r['ours'], r['floor'])} | {_ratio(r['ours'], r['sb3'])} | "
                     f"{_ratio(r['ours'], r['rejax'])} |")
    lines += ["", "| runs | GFLOP/s (% of matmul peak) ours / floor / SB3 / rejax | compile s ours / floor / rejax | "
              "peak RSS MiB ours+floor / rejax / SB3 per process | median steps/s ours / floor / rejax / SB3 | "
              "SB3 processes x threads |", "|---:|---:|---:|---:|---:|---:|"]
    for r in table:
        def pct(g):
            """GFLOP/s and its share of the large-matmul rate."""
            if g is None:
                return "—"
            return f"{g:.1f} ({100 * g / r['peak_gflops']:.0f}%)" if r["peak_gflops"] else f"{g:.1f}"
        sb3 = f"{r['sb3_procs']} x {r['sb3_threads']}" if r["sb3_procs"] else "—"
        lines.append(f"| {r['runs']} | {pct(r['ours_gflops'])} / {pct(r['floor_gflops'])} / {pct(r['sb3_gflops'])} / "
                     f"{pct(r['rejax_gflops'])} | "
                     f"{_num(r['ours_compile'], 1)} / {_num(r['floor_compile'], 1)} / {_num(r['rejax_compile'], 1)} | "
                     f"{_num(r['jax_rss'])} / {_num(r['rejax_rss'])} / {_num(r['sb3_rss'])} | "
                     f"{_num(r['ours_median'], 1)} / {_num(r['floor_median'], 1)} / {_num(r['rejax_median'], 1)} / "
                     f"{_num(r['sb3_median'], 1)} | "
                     f"{sb3} |")
    return "\n".join(lines)


def flops_lines(results: dict) -> list[str]:
    """FLOPs per update (analytic and XLA), per env step, and the machine's measured matmul rate."""
    f = analytic(results)
    peak = results.get("peak", {})
    xla = _get(peak, "xla_update_flops")
    sizes = _get(peak, "sizes") or {"hidden": [256, 256], "batch_size": 256}
    lines = [f"FLOPs per update (batch {sizes['batch_size']}, {'x'.join(map(str, sizes['hidden']))} actor and twin "
             f"critics): analytic {f['update_flops'] / 1e6:.1f} "
             f"MFLOP of matmuls (critic loss {f['critic_loss_flops'] / 1e6:.1f}, actor loss "
             f"{f['actor_loss_flops'] / 1e6:.1f}); XLA cost_analysis "
             + (f"{xla / 1e6:.1f} MFLOP (analytic / XLA = {f['update_flops'] / xla:.3f})" if xla else "unavailable")
             + f"; {f['actor_params'] + f['critic_params']:,} parameters."]
    act, env_step = _get(peak, "xla_act_flops"), _get(peak, "xla_env_step_flops")
    if act is not None or env_step is not None:
        lines.append(f"Per env step ours also runs the policy ({_num(act)} FLOP, XLA) and the env step "
                     f"({_num(env_step)} FLOP, XLA); ours' GFLOP/s counts update + policy + env step.")
    big, small = _get(peak, "matmul_large"), _get(peak, "matmul_256")
    if big:
        lines.append(f"Measured fp32 matmul rate: {big['gflops']:.1f} GFLOP/s ({big['n']}^3 jnp.dot, the '% peak' "
                     f"base); {small['gflops']:.1f} GFLOP/s for a chain of 256x256x256 products.")
    return lines


def format_record(results: dict, marks: list[str] = ()) -> str:
    """The RESULTS.md section: tables, targets, diagnosis, machine, load, settings and the command; ``marks``
    (a recording under load says so) under its heading."""
    m, a = results["machine"], results["args"]
    table = rows(results)
    jv = next((_get(v, "versions") for v in results["jax"].values() if _get(v, "versions")), {}) or {}
    sb3v = next((_get(v, "versions") for v in results["sb3"].values() if _get(v, "versions")), {}) or {}
    rjv = next((_get(v, "versions") for v in results["rejax"].values() if _get(v, "versions")), {}) or {}
    lines = [SECTION_BEGIN, "## SAC training throughput (total env steps/s over all runs, one update per step)", "",
             *marks, format_tables(results), ""]
    lines += [f"**{v}**" if "MISSED" in v or "MET" in v else v for v in verdicts(table)]
    lines.append("")
    lines += [f"- {x}" for x in flops_lines(results)]
    for note in diagnosis(table):
        lines.append(f"- Floor gap, {note}.")
    for r in table:
        if r["sb3_trials"] and len(r["sb3_trials"]) > 1:
            trials = ", ".join(f"{t} torch thread(s) {v:.1f} steps/s" for t, v in r["sb3_trials"].items())
            lines.append(f"- SB3, {r['runs']} run(s), one process: {trials} (the table keeps the faster).")
        elif len(r["sb3_per_process"]) > 1:
            each = " + ".join(f"{v:.1f}" for v in r["sb3_per_process"])  # each process's best window
            lines.append(f"- SB3, {r['runs']} runs: {each} steps/s from its {len(r['sb3_per_process'])} concurrent "
                         f"processes.")
    for r in table:
        for part, err in r["errors"].items():
            lines.append(f"- {r['runs']} runs, {part}: not measured ({err}).")
    for part, why in results.get("skipped", {}).items():
        lines.append(f"- {part}: skipped ({why}).")
    lines += [
        f"- Command: `{results['command']}` (commit {results['commit']}, {results['date']})",
        f"- Machine: {m['cpu']}; {m['logical_cores']} logical cores ({m['usable_cores']} usable); Python "
        f"{m['python']}; jax {jv.get('jax')} / jaxlib {jv.get('jaxlib')} ({jv.get('backend')}, {jv.get('devices')} "
        f"device), flax {jv.get('flax')}, optax {jv.get('optax')}; torch {sb3v.get('torch')}, stable-baselines3 "
        f"{sb3v.get('stable-baselines3')}, gymnasium {sb3v.get('gymnasium')}; rejax {rjv.get('rejax')} with gymnax "
        f"{rjv.get('gymnax')} (its own venv, `python benchmarks/make_peer_venvs.py`, jax {rjv.get('jax')})",
        f"- Load before: `{results['load_before']}`; after: `{results['load_after']}`"
        + (f"; other work {others:.2f} cores during the run" if (others := (results.get("load_watch") or {})
                                                                  .get("others")) is not None else ""),
    ]
    lines += [
        f"- Settings: paper env and SAC (256x256, batch 256, buffer 300,000, Adam 1e-3, gamma 0.99, tau 1e-3, one "
        f"update per env step after 256 transitions); runs = 4 rewards x N/4 seeds (RFAC x N seeds when N is not a "
        f"multiple of 4); ours and rejax: {a['steps']} steps per compiled chunk, best (and median) of {a['chunks']} "
        f"timed chunks after the fill; floor: the bare `Trainer.update` vmapped over the runs, {a['steps']} per "
        f"call on random minibatches, its calls alternating with ours in one process; SB3: concurrent learners "
        f"(processes x torch threads above), {a['chunks']} windows of {a['sb3_seconds']:g} s after {SB3_WARMUP} "
        f"steps past learning_starts, rates summed per window, best (and median) window (for runs > processes an "
        f"upper bound of that many SB3 learners). Ours, rejax and SB3 in processes of their own take turns: each "
        f"one's set-up, then {a['chunks']} rounds of one timed chunk or window each, the others idle meanwhile.",
        "- Compile: `jit(...).lower(...).compile()` timed; peak RSS: `ru_maxrss` of each measuring process (ours "
        "and the floor share one).",
        SECTION_END]
    return "\n".join(lines) + "\n"
