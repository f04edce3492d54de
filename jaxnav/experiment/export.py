"""A trained run's policies as files (``jaxnav.policy``'s format), and the card that lists them.

``eval.py RUN_DIR --export-policies DIR`` writes one policy file per run (``policy_file_name``), records
each in ``DIR/policies.json`` and regenerates the table between the markers of ``DIR/README.md``, with
each policy's outcome from the paper start and, from ``--starts N``, its success rate from random
starts beside the go-to-pose controller's.
"""

from __future__ import annotations

import json
from pathlib import Path

import jax
import numpy as np

from jaxnav._files import atomic_write
from jaxnav.experiment.build import Experiment
from jaxnav.experiment.config import training_command
from jaxnav.policy import PolicyError, save_policy

CARD_FILE, CARD_DATA_FILE = "README.md", "policies.json"
CARD_BEGIN, CARD_END = "<!-- policies:begin -->", "<!-- policies:end -->"


def _percent(k: int, n: int, interval) -> str:
    """'k/n (p %, 95 % CI lo-hi %)'."""
    return f"{k}/{n} ({100 * k / n:.0f} %, 95 % CI {100 * interval[0]:.0f}-{100 * interval[1]:.0f} %)"


def _card_row(e: dict) -> str:
    """One policy's row of the card table."""
    p = e["paper_start"]
    paper = f"reached in {p['steps']} steps" if p["reached"] else f"not reached ({p['ended']} after {p['steps']} steps)"
    starts = ctrl = "not evaluated"
    if e.get("starts"):
        st = e["starts"]
        starts = _percent(st["reached"], st["n"], st["interval"]) + f", start seed {st['seed']}"
        if e.get("controller_starts"):
            c = e["controller_starts"]
            ctrl = _percent(c["reached"], c["n"], c["interval"])
    trained = f"{e['reward']} seed {e['seed']}, {e['episodes_trained']} episodes"
    if e.get("twin_file"):
        trained += f", derived from `{e['twin_file']}` (its bonus never fired, so the runs are bit-identical)"
    return (f"| `{e['file']}` | {trained} | {paper} | "
            f"{starts} | {ctrl} | `{e['training_command']}` |")


_RECORD_KEYS = ("file", "reward", "seed", "episodes_trained", "training_command", "paper_start")


def read_policy_records(out_dir) -> dict[str, dict]:
    """The records of ``DIR/policies.json`` by file name (none if it does not exist); PolicyError if it is
    unreadable or a record lacks a field, so an export can refuse before it writes anything."""
    path = Path(out_dir) / CARD_DATA_FILE
    if not path.exists():
        return {}
    try:
        records = json.loads(path.read_text())
        missing = [k for e in records for k in _RECORD_KEYS if k not in e]
        if missing:
            raise KeyError(", ".join(sorted(set(missing))))
        return {e["file"]: e for e in records}
    except (OSError, ValueError, KeyError, TypeError) as err:
        raise PolicyError(f"{path}: unreadable policy records ({err}); move it away to start afresh") from None


def write_policy_card(out_dir, entries: list[dict], stage=None) -> list[Path]:
    """Record ``entries`` (one per exported policy file, replacing older ones of the same file) in
    ``DIR/policies.json`` and regenerate the table between the markers of ``DIR/README.md``, whose other
    text is kept (a new README gets a heading and a loading example). Records whose file is gone are
    dropped. With ``stage`` the two files are written there (DIR's to be, beside policy files staged
    there), read from DIR."""
    out_dir = Path(out_dir)
    into = out_dir if stage is None else Path(stage)
    data_path, card_path = into / CARD_DATA_FILE, out_dir / CARD_FILE
    known = read_policy_records(out_dir)
    known.update({e["file"]: e for e in entries})
    records = [known[name] for name in sorted(known) if (out_dir / name).exists() or (into / name).exists()]
    atomic_write(data_path, lambda f: f.write(json.dumps(records, indent=2) + "\n"))
    table = "\n".join([CARD_BEGIN, "| policy | trained | from the paper start (deterministic) | from random "
                       "collision-free starts | go-to-pose controller on the same starts | training command |",
                       "|---|---|---|---|---|---|", *(_card_row(e) for e in records), CARD_END])
    text = card_path.read_text() if card_path.exists() else (
        "# Trained policies\n\nEach file loads without a run directory:\n\n```python\nimport jax, jaxnav\n\n"
        f"policy = jaxnav.load_policy(\"{out_dir.name}/<file>.npz\")\n"
        "obs, state = policy.env.reset(jax.random.PRNGKey(0), policy.params)\n"
        "action = policy.act(obs)  # deterministic tanh(mean); jit and vmap as you like\n"
        "ep = policy.episode()     # eval.py's deterministic episode from the trained start\n```\n\n"
        "The table is written by `eval.py RUN_DIR --export-policies DIR` (rates from `--starts N`).\n\n"
        f"{CARD_BEGIN}\n{CARD_END}\n")
    if CARD_BEGIN not in text or CARD_END not in text:
        text = text.rstrip("\n") + f"\n\n{CARD_BEGIN}\n{CARD_END}\n"
    head, rest = text.split(CARD_BEGIN, 1)
    text = head + table + rest.split(CARD_END, 1)[1]
    atomic_write(into / CARD_FILE, lambda f: f.write(text))
    return [data_path, into / CARD_FILE]


def policy_file_name(preset: str, reward: str, seed: int) -> str:
    """``<reward>-seed<k>.npz``, prefixed ``<preset>-`` outside the paper's preset, since the remedy
    presets share one reward (POTENTIAL) and differ in the robot and the observation."""
    return f"{'' if preset == 'paper' else preset + '-'}{reward}-seed{seed}.npz"


def check_export_free(exp: Experiment, out_dir, labels=None, name: str | None = None) -> None:
    """Refuse an export that would replace a policy file already in ``out_dir`` (nothing is ever overwritten
    silently), before anything is computed."""
    taken = [file for reward, seed in exp.spec.labels if labels is None or (reward, seed) in labels
             if (Path(out_dir) / (file := policy_file_name(name or exp.config.preset, reward, seed))).exists()]
    if taken:
        raise PolicyError(f"{out_dir} already holds {', '.join(taken)}: an export never replaces a policy file; move "
                          "it away first, or export into another --export-policies folder or under another "
                          "--export-name (nothing was written)")


def export_run_policies(exp: Experiment, states, out_dir, labels=None, meta: dict | None = None,
                        name: str | None = None) -> list[Path]:
    """One policy file (``policy_file_name`` of ``name``, default the run's preset) per run of a trained
    experiment (or the runs in ``labels``)."""
    params = jax.device_get(exp.trainer.inputs.env_params)
    actor_params = jax.device_get(states.learner.actor_params)
    written = []
    for i, (reward, seed) in enumerate(exp.spec.labels):
        if labels is not None and (reward, seed) not in labels:
            continue
        take = lambda x: x[i]  # noqa: E731 - one run's slice of the runs axis
        run_params = jax.tree_util.tree_map(take, params)
        run_meta = {"reward": reward, "seed": int(seed), "episodes_trained": int(np.asarray(states.episode)[i]),
                    **(meta or {})}
        written.append(save_policy(Path(out_dir) / policy_file_name(name or exp.config.preset, reward, seed), exp.env,
                                   run_params, jax.tree_util.tree_map(take, actor_params), exp.config.hidden,
                                   run_meta))
    return written


def export_with_card(exp: Experiment, states, results: dict, out_dir, labels=None, name=None,
                     stage=None) -> list[str]:
    """Write the policy files of ``labels`` (default: every run; files named after ``name``, default the
    preset) and their rows in ``DIR/README.md``; with ``stage``, into that folder instead, to be moved
    into DIR (``jaxnav.experiment.outputs``)."""
    command = training_command(exp.config)
    files = export_run_policies(exp, states, out_dir if stage is None else stage, labels, name=name, meta={
        "source_run": results["run_dir"], "training_command": command,
        "trained_with": "jaxnav " + str(exp.config.preset)})
    by_run = {(r["reward"], r["seed"]): r for r in results["runs"]}
    starts = {(r["reward"], r["seed"]): r for r in results.get("starts", {}).get("runs", [])}
    controller = results["baseline"].get("starts")
    entries = []
    chosen = [(r, int(k)) for r, k in exp.spec.labels if labels is None or (r, k) in labels]
    for path, label in zip(files, chosen):  # export_run_policies keeps the runs' order
        run = by_run[label]
        entry = {"file": path.name, "reward": run["reward"], "seed": run["seed"],
                 "episodes_trained": run["episodes_trained"], "training_command": command,
                 "source_run": results["run_dir"],
                 "paper_start": {"reached": bool(run["reached"]), "ended": run["ended"], "steps": run["steps"]}}
        s = starts.get((run["reward"], run["seed"]))
        if s is not None:
            entry["starts"] = {"reached": s["reached"], "n": s["n"], "interval": list(s["success_interval"]),
                               "seed": results["starts"]["seed"], "margin": results["starts"]["margin"]}
            entry["controller_starts"] = {"reached": controller["reached"], "n": controller["n"],
                                          "interval": list(controller["success_interval"])}
        entries.append(entry)
    return [str(p) for p in files] + [str(p) for p in write_policy_card(out_dir, entries, stage)]


__all__ = ["CARD_FILE", "CARD_DATA_FILE", "policy_file_name", "check_export_free", "export_run_policies",
           "read_policy_records",
           "write_policy_card", "export_with_card"]
