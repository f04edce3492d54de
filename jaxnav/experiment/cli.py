"""The command lines of the experiment: ``train.py`` / ``jaxnav-train`` and ``eval.py`` / ``jaxnav-eval``.

``python -m jaxnav train ...`` and ``python -m jaxnav eval ...`` run the same. The scripts at the
repository's top are thin wrappers, so a pip-installed package has the whole experiment.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shlex
import sys
from pathlib import Path

from jaxnav.errors import JaxnavError
from jaxnav.experiment import distributed, workers
from jaxnav.experiment.config import BriefUsageParser, parse_command_line
from jaxnav.experiment.locks import RunDirBusy, held_by_parent
from jaxnav.experiment.pipeline import evaluate_run_dir
from jaxnav.experiment.report import undertrained_note
from jaxnav.experiment.planner_eval import DEFAULT_SETTING, parse_setting
from jaxnav.experiment.rundir import CONFIG_FILE, checkpoint_sources
from jaxnav.experiment.training import settle_config, train
from jaxnav.experiment.study import REWARD_NAMES
from jaxnav.rollout import HEADINGS

TRAIN_DOC = """Train SAC on the paper's navigation task: four reward variants x seeds in one compiled program.

    python train.py                      # preset paper: RFAC, RFWAC, RFWSR, RFWSRAC x 1 seed x 1000 episodes
    python train.py --preset smoke       # the whole pipeline in about a minute
    python train.py --preset remedy      # a policy that navigates (not the paper's): PATH reward, 5 seeds x 3000
    python train.py --out runs/x --resume
    python train.py --extend runs/x --episodes 2000 --out runs/x-2000   # train a finished run on, in a new directory
"""

EVAL_DOC = """Evaluate a trained run directory: Table 8 (Eq. 17, 18), Figures 9-13, an animated GIF and results.json.

    python eval.py runs/paper                 # writes table8.md, results.json, fig9..fig13 PNGs, evaluation.gif
    python eval.py runs/paper --starts 50     # also: success rate from 50 random collision-free start poses
    python eval.py runs/remedy --starts 100 --headings high --planner   # headings in (pi, 2pi); the ceiling planner too
    python eval.py runs/smoke --out runs/ev   # write the outputs elsewhere
    python eval.py runs/x --export-policies policies/   # one policy file per run (jaxnav.load_policy)
    python eval.py runs/x --starts 50 --export-policies policies/ --export-runs RFAC/seed0   # one, with its rates
"""


def _invocation() -> str:
    """How the user called us: 'script', 'console' (jaxnav-train) or 'module' (python -m jaxnav)."""
    spec = getattr(sys.modules.get("__main__"), "__spec__", None)
    if spec is not None and spec.name == "jaxnav.__main__":
        return "module"
    invoked = os.path.basename(sys.argv[0]) if sys.argv and sys.argv[0] else ""
    return "console" if invoked.startswith("jaxnav-") else "script"


def _prog(which: str) -> str:
    """The program name for usage lines and error prefixes: ``train.py``, ``jaxnav-train`` or
    ``python -m jaxnav train``."""
    return {"script": f"{which}.py", "console": f"jaxnav-{which}", "module": f"python -m jaxnav {which}"}[_invocation()]


def _command(which: str) -> str:
    """The command to type for a follow-up step, in the form the user called us."""
    return {"script": f"python {which}.py", "console": f"jaxnav-{which}",
            "module": f"python -m jaxnav {which}"}[_invocation()]


def _as_invoked(message) -> str:
    """A message with the commands it names in the form the user called us: the library names them
    ``jaxnav-train`` / ``jaxnav-eval`` (and a run's recorded command ``python train.py ...``), which work
    wherever jaxnav is installed, since it cannot know how it was called."""
    text = str(message)
    for which in ("train", "eval"):
        text = re.sub(rf"(?<![\w./-])(?:python {which}\.py|jaxnav-{which})(?![\w.-])", _command(which), text)
    return text


def _again(argv) -> str:
    """This command's arguments, quoted for the shell, to run it again."""
    return " ".join(shlex.quote(a) for a in (sys.argv[1:] if argv is None else argv))


def _examples(doc: str) -> str:
    """The example lines of a command's doc (all but its first line) as the ``--help``'s examples section, with
    the commands in the form the user called us."""
    return "examples:\n" + _as_invoked(doc.split("\n", 1)[1].strip("\n"))


def _os_error(err: OSError) -> str:
    """An OSError as one line: what failed, on which file."""
    where = f": {err.filename}" if getattr(err, "filename", None) else ""
    return f"{err.strerror or type(err).__name__}{where}"


def _train_all(cfg, explicit):
    """Every run of the config, in this process or in one worker process per core: (the settled config, out,
    this process's FitResult or None, whether anything was trained)."""
    # Settled once (an --extend's new directory made here, its workers then resume it).
    cfg = settle_config(cfg, explicit)
    count = workers.resolve_workers(cfg.workers, cfg.num_runs, cfg.run_group)
    if count == 1 and cfg.one_core_workers:  # in this process XLA has seen every core: other bits
        raise workers.WorkerFailed(
            "--one-core-workers needs 2 or more workers, and this run resolves to 1 (--workers, --run-group or "
            f"the usable cores); on one core `taskset -c K {_command('train')} ...` computes the same bits")
    if count == 1:
        out, result = train(cfg)
        return cfg, out, result, result is not None
    out, summary = workers.train_workers(cfg, count)
    _print_done(out, summary)
    return cfg, out, None, summary["this_session"]["env_steps"] > 0


def _print_done(out, summary: dict) -> None:
    """The final line of several processes' training, from summary.json (so the two agree)."""
    latest = summary["this_session"]
    print(f"done: {out} ({latest['env_steps']:,} env steps in {latest['wall_seconds']:,.1f} s on "
          f"{summary['workers']} processes, {latest['env_steps_per_second']:,.1f} steps/s)")


def _job_main(cfg, explicit) -> int:
    """train.py as one process of a jax.distributed job: its share of the runs, its exit code. An outcome the
    processes agreed on ends through JAX's shutdown barrier; one of this process alone, or another process
    lost, ends it at once (``distributed.abandon``), its last word left for the others."""
    prog = _prog("train")
    try:
        job = distributed.initialize(cfg)  # before anything starts a JAX backend
    except JaxnavError as err:
        print(f"{prog}: error: {err}", file=sys.stderr)
        return 2
    quiet = held_by_parent(cfg.out or "runs/" + cfg.preset)  # started by --workers, which reports for the job
    try:
        workers.pin_to_assigned_core()  # a process of --workers: on its own core once XLA has started
        out, result = train(settle_config(cfg, explicit), job=job)
    except distributed.ProcessLost as err:
        print(f"{prog}: error: {err}", file=sys.stderr)
        distributed.abandon(job, str(err), 2)
    except BaseException as err:
        stopped = isinstance(err, KeyboardInterrupt)
        if not job.agreed_exit:  # the others learn it from here (a second Ctrl-C: at once)
            word = " ".join(str(err).split()) or type(err).__name__
            if not stopped:
                print(f"{prog}: error: {word}", file=sys.stderr)
            distributed.abandon(job, word, 130 if stopped else 2)
        distributed.shutdown(job)
        if stopped:
            if not quiet:
                print(f"\n{prog}: interrupted; every process checkpointed; continue with the same commands and "
                      f"--resume", file=sys.stderr)
            return 130
        if isinstance(err, JaxnavError):
            print(f"{prog}: error: {' '.join(str(err).split())}", file=sys.stderr)
            return BUSY_EXIT_CODE if isinstance(err, RunDirBusy) else 2
        raise
    distributed.shutdown(job)
    if not quiet:
        if job.index == 0 and result is not None and job.count > 1:
            _print_done(out, json.loads((Path(out) / "summary.json").read_text()))
        elif result is not None:
            print(f"done: {out}, process {job.index} of {job.count} ({result.env_steps:,} env steps)")
        print(f"next: {_command('eval')} {out}")  # a job's processes leave the evaluation to eval.py
    return 0


BUSY_EXIT_CODE = 75  # EX_TEMPFAIL: another process trains the run directory now; try again later


def train_main(argv=None) -> int:
    """train.py: parse, build, run, report."""
    cfg, explicit = parse_command_line(argv, description=TRAIN_DOC.splitlines()[0], prog=_prog("train"),
                                       examples=_examples(TRAIN_DOC))
    if distributed.requested(cfg):  # one process of a jax.distributed job (--workers starts such processes)
        return _job_main(cfg, explicit)
    try:
        settled, out, result, trained = _train_all(cfg, explicit)
    except workers.WorkerFailed as err:
        if str(err):  # else process 0 of the job said why, on this terminal
            print(f"{_prog('train')}: error: {err}", file=sys.stderr)
        return 2
    except RunDirBusy as err:
        print(f"{_prog('train')}: error: {_as_invoked(err)}", file=sys.stderr)
        return BUSY_EXIT_CODE
    except JaxnavError as err:
        print(f"{_prog('train')}: error: {_as_invoked(err)}", file=sys.stderr)
        return 2
    except OSError as err:
        out_dir = cfg.out or "runs/" + cfg.preset
        if not Path(out_dir).exists():  # an --extend takes its new directory back: nothing to resume
            print(f"{_prog('train')}: error: cannot write the run directory ({_os_error(err)}); nothing was kept, "
                  f"run `{_command('train')} {_again(argv)}` again once it can be written", file=sys.stderr)
            return 2
        # full disk, unwritable directory: checkpoints are written atomically, so the last one is intact
        print(f"{_prog('train')}: error: cannot write the run directory ({_os_error(err)}); the last checkpoint is "
              f"kept, continue with `{_command('train')} --out {out_dir} --resume`", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        out_dir = cfg.out or "runs/" + cfg.preset
        if not (Path(out_dir) / CONFIG_FILE).exists():  # stopped while setting up: there is nothing to resume
            print(f"\n{_prog('train')}: interrupted before the run directory was made; nothing was written, run "
                  f"`{_command('train')} {_again(argv)}` again to start", file=sys.stderr)
            return 130
        where = ("from the last checkpoint" if checkpoint_sources(out_dir)
                 else "(no checkpoint was written yet, so it starts from the beginning)")
        print(f"\n{_prog('train')}: interrupted; continue {where} with "
              f"`{_command('train')} --out {out_dir} --resume`", file=sys.stderr)
        return 130
    if result is not None:
        rate = result.env_steps / max(result.wall_seconds, 1e-9)
        print(f"done: {out} ({result.env_steps:,} env steps in {result.wall_seconds:,.1f} s, {rate:,.1f} steps/s)")
    if not settled.evaluate or not trained:  # a finished run resumed trains nothing: eval.py is there
        print(f"next: {_command('eval')} {out}")
        return 0
    print(f"evaluating {out} (as {_command('eval')} does; --no-evaluate skips it)", flush=True)
    return _evaluate(_prog("train"), out, lambda: evaluate_run_dir(out))


def _evaluate(prog: str, run_dir, run) -> int:
    """Run an evaluation, print its summary, and turn its refusals into one line and exit code 2."""
    try:
        results = run()
    except ImportError as err:  # the core install has no matplotlib
        print(f"{prog}: error: the figures need the experiment extra ({err.name or err}): "
              f"pip install 'jaxnav[experiment]', then `{_command('eval')} {run_dir}`", file=sys.stderr)
        return 2
    except (JaxnavError, ValueError) as err:
        print(f"{prog}: error: {_as_invoked(' '.join(str(err).split()))}", file=sys.stderr)
        return 2
    except OSError as err:  # the outputs move into place all or none (jaxnav.experiment.outputs)
        print(f"{prog}: error: cannot write the outputs ({_os_error(err)}); no file was written", file=sys.stderr)
        return 2
    except KeyboardInterrupt:  # the same: staged files are removed, none was moved into place
        print(f"\n{prog}: interrupted; no output was written (they move into place together at the end); run "
              f"`{_command('eval')} {run_dir} ...` again to evaluate", file=sys.stderr)
        return 130
    _print_results(results, run_dir)
    return 0


def eval_args(argv=None) -> argparse.Namespace:
    """The command line of eval.py / jaxnav-eval."""
    parser = BriefUsageParser(prog=_prog("eval"), description=EVAL_DOC.splitlines()[0],
                              epilog=_examples(EVAL_DOC), formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("run_dir", metavar="RUN_DIR",
                        help="run directory written by train.py (config.json, checkpoint.npz, metrics.csv)")
    parser.add_argument("--starts", type=int, default=0, metavar="N",
                        help="also evaluate each policy from N random collision-free start poses (default: 0, off)")
    parser.add_argument("--out", default=None, metavar="DIR", help="output directory (default: RUN_DIR itself)")
    parser.add_argument("--seed", type=int, default=0, metavar="S",
                        help="seed of the random start poses, so they are reproducible (default: 0)")
    parser.add_argument("--margin", type=float, default=0.25, metavar="M",
                        help="start poses keep M metres more than the collision distance from obstacles "
                             "(default: 0.25)")
    parser.add_argument("--headings", default="wrapped", choices=list(HEADINGS),
                        help="the random starts' headings: wrapped [-pi, pi), high (pi, 2pi) or legal (-2pi, 2pi), "
                             "every heading the theta limit allows (default: wrapped); the positions are the same")
    parser.add_argument("--planner", nargs="?", const=DEFAULT_SETTING, default=None, metavar="SETTING",
                        help="with --starts N: also drive a planner from the same starts: time-to-go (the default: "
                             "the task's minimum-time value function; time-to-go:CxT for C m x T rad cells) or "
                             "MPPI's SxH (S samples x H steps); it knows the map, a policy does not")
    parser.add_argument("--no-figures", dest="figures", action="store_false",
                        help="write the numbers only (table8.md, results.json, trajectories.npz): no figure, no GIF, "
                             "and no need for matplotlib")
    parser.add_argument("--export-policies", default=None, metavar="DIR",
                        help="also write each run's policy as DIR/[<preset>-]<reward>-seed<k>.npz (the preset named "
                             "unless it is paper; jaxnav.load_policy reads it)")
    parser.add_argument("--export-runs", default=None, metavar="R/seedK,...",
                        help="with --export-policies: only these runs, e.g. RFAC/seed0,POTENTIAL/seed3 (default: "
                             "every run); DIR/README.md gains a row per file with its success rates")
    parser.add_argument("--export-name", default=None, metavar="NAME",
                        help="with --export-policies: name the files DIR/NAME-<reward>-seed<k>.npz instead of after "
                             "the preset, e.g. for a run trained with flags beyond its preset")
    parser.add_argument("--derive", default="", metavar="V1,V2",
                        help="reward variants to derive, not train: each from the trained variant that differs from "
                             "it only in the bonus weight, for every seed whose bonus never fired (else refused, "
                             "naming the runs to train)")
    parser.add_argument("--with", dest="supplies", action="append", default=[], metavar="RUN_DIR",
                        help="another run directory of the same task whose trained runs stand in where --derive "
                             "cannot derive (repeatable)")
    args = parser.parse_args(argv)
    args.derive = [v.strip() for v in args.derive.split(",") if v.strip()]
    unknown = [v for v in args.derive if v not in REWARD_NAMES]
    if unknown:
        parser.error(f"--derive: unknown reward variant(s) {unknown}; choose from {', '.join(REWARD_NAMES)}")
    if args.export_runs is not None:
        if args.export_policies is None:
            parser.error("--export-runs needs --export-policies DIR")
        args.export_runs = [_run_label(parser, text) for text in args.export_runs.split(",") if text.strip()]
        if not args.export_runs:
            parser.error("--export-runs names no run (e.g. RFAC/seed0,RFWAC/seed0)")
    if args.export_name is not None:
        if args.export_policies is None:
            parser.error("--export-name needs --export-policies DIR")
        if not re.fullmatch(r"[A-Za-z0-9][A-Za-z0-9._-]*", args.export_name):
            parser.error(f"--export-name: {args.export_name!r} is not a file-name stem "
                         f"(letters, digits, '.', '_', '-')")
    if args.starts < 0:
        parser.error(f"--starts must be >= 0, got {args.starts}")
    if args.margin < 0:
        parser.error(f"--margin must be >= 0, got {args.margin}")
    if args.planner is not None:
        if args.starts == 0:
            parser.error("--planner needs --starts N (it is evaluated on the random starts)")
        try:
            parse_setting(args.planner)
        except JaxnavError as err:
            parser.error(f"--planner: {err}")
    return args


def _run_label(parser, text: str) -> tuple[str, int]:
    """'RFAC/seed0' (or 'RFAC/0') -> ('RFAC', 0); a usage error otherwise."""
    reward, _, seed = text.strip().partition("/")
    seed = seed[4:] if seed.startswith("seed") else seed
    try:
        return reward, int(seed)
    except ValueError:
        parser.error(f"--export-runs: {text.strip()!r} is not REWARD/seedK (e.g. RFAC/seed0)")


def eval_main(argv=None) -> int:
    """eval.py: parse, build, run, report."""
    args = eval_args(argv)
    return _evaluate(_prog("eval"), args.run_dir, lambda: evaluate_run_dir(
        args.run_dir, out=args.out, starts=args.starts, seed=args.seed, margin=args.margin,
        export_policies=args.export_policies, export_runs=args.export_runs, derive=args.derive,
        supplies=args.supplies, export_name=args.export_name, headings=args.headings, planner=args.planner,
        figures=args.figures))


def _print_results(results: dict, run_dir) -> None:
    """The console summary of an evaluation: each run's episode, the controller's, the files written (by
    folder) and, for runs short of their episodes, a notice."""
    for r in results["runs"]:
        x, y, theta = r["final"]
        print(f"{r['reward']:>8}/seed{r['seed']}: ended {r['ended']:<11} after {r['steps']:>3} steps at "
              f"({x:.2f}, {y:.2f}, {theta:.2f}); AE% (Eq. 18) {r['average_error_percent']:.2f}; "
              f"target {'reached' if r['reached'] else 'not reached'}")
    b = results["baseline"]
    print(f"{b['reward']:>13} (classical): ended {b['ended']} after {b['steps']} steps; target "
          f"{'reached' if b['reached'] else 'not reached'}"
          + (f"; from random starts {100 * b['starts']['success_rate']:.0f} %" if "starts" in b else ""))
    for variant, s in results.get("starts", {}).get("variants", {}).items():
        print(f"{variant:>8}: success from {results['starts']['n']} random starts "
              f"{100 * s['success_rate']['mean']:.0f} %")
    if "planner" in results:
        p = results["planner"]
        print(f"{p['label']} (knows the map): success from the same starts "
              f"{100 * p['starts']['success_rate']:.0f} % in {p['seconds']:.0f} s")
    folders: dict[str, list[str]] = {}
    for path in results["written"]:
        folders.setdefault(str(Path(path).parent), []).append(Path(path).name)
    print("wrote " + "; ".join(f"{len(names)} file{'s' if len(names) > 1 else ''} to {folder}: {', '.join(names)}"
                               for folder, names in folders.items()))
    short = undertrained_note(results)
    if short:
        print(f"note: {short}; this evaluates the policies as they are now (a stopped run continues with "
              f"`{_command('train')} --out {run_dir} --resume`)")


def main(argv=None) -> int:
    """``python -m jaxnav {train,eval} ...``."""
    argv = list(sys.argv[1:] if argv is None else argv)
    commands = {"train": train_main, "eval": eval_main}
    if not argv or argv[0] not in commands:
        print("usage: python -m jaxnav {train,eval} [options]   (each command has --help)", file=sys.stderr)
        return 2
    return commands[argv[0]](argv[1:])


__all__ = ["train_main", "eval_main", "main", "eval_args"]
