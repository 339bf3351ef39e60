"""``dockbench``: the suite's command line.

Subcommands:

* ``demo``       one docking episode with the scripted controller: outcome + map PNG
* ``train``      train the TorchRL PPO docking agent (``agents/train.py``; ``--help`` there)
* ``finetune-tree``  fine-tune a linear model tree's leaf models with PPO, splits fixed
                 (``agents/train.py``, ``agents/tree_actor.py``)
* ``starts``     the fixed 1000-start sets under ``results/starts/`` (``bench/starts.py``)
* ``evaluate``   run a controller (policy, tree, tree beside policy) from a start set and record
                 every episode; Table I scores (``bench/rollouts.py``)
* ``distill``    iterative distillation of the policy into a linear model tree (``bench/distill.py``)
* ``matrix``     the benchmark matrix over tree settings (``bench/matrix.py``)
* ``benchmark``  the main job, the paper's Table I: shipped policy, 681 leaves, ``results/benchmark.md``
                 (``bench/table1.py``)
* ``figures``    the paper's figures: paths, attributions, tree path, GIF (``bench/figures.py``)
* ``compare-explainers``  LMT eq. 8 against Kernel SHAP, LIME, Integrated Gradients
                 (``bench/explainers.py``)
* ``suite``      controllers on every variant's fixed starts, by level, with intervals (``bench/suite.py``)
* ``shift``      surrogates beside their policy on every variant: fidelity, gaps, alarms (``bench/shift.py``)
* ``rules``      a tree on one page: rules and leaf equations in physical units, reach (``bench/rules.py``)
* ``export``     a tree as one self-contained C function or an ONNX model (``bench/export_tree.py``)
* ``view``       an episode viewer: one self-contained HTML page from saved rollouts (``bench/viewer.py``)
* ``bench-env``  environment speed benchmark (``bench/bench_env.py``)
* ``bench-lmt``  linear model tree against its peers (``bench/bench_lmt.py``)

``explain`` and ``explainers`` still run ``figures`` and ``compare-explainers``, saying so.
"""

from __future__ import annotations

from common.threads import passive_wait

# Before anything imports torch: with another busy process on 2 cores, OpenMP's spinning
# threads collapse torch's throughput; passive waiting avoids it.
passive_wait()

import argparse  # noqa: E402
import json  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402


def _demo(args: argparse.Namespace) -> int:
    import gymnasium as gym
    import numpy as np

    import envs  # noqa: F401
    from bench.scripted import ScriptedDockingController
    from envs import plotting

    env = gym.make(f"envs:{args.env}").unwrapped
    controller = ScriptedDockingController(env.sim.model)
    obs, info = env.reset(seed=args.seed)
    path = [env.sim.pose()[0].copy()]
    total, t0 = 0.0, time.perf_counter()
    while True:
        obs, reward, terminated, truncated, info = env.step(controller(obs))
        total += reward
        path.append(info["pose"].copy())
        if terminated or truncated:
            break
    wall = time.perf_counter() - t0
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    png = out / "map.png"
    plotting.save_map(png, env.sim.harbour, {"scripted controller": np.array(path)},
                      title=f"{args.env} seed {args.seed}: {info['outcome']} after {info['steps']} steps")
    summary = {"env": args.env, "seed": args.seed, "outcome": info["outcome"], "steps": info["steps"],
               "return": round(total, 3), "final_berth_distance_m": round(info["berth_distance"], 3),
               "wall_s": round(wall, 3), "map": str(png)}
    print(json.dumps(summary, indent=2))
    env.close()
    return 0


def _train(args: argparse.Namespace) -> int:
    from agents import train

    return train.main(args.rest)


def _finetune_tree(args: argparse.Namespace) -> int:
    from agents import train

    return train.finetune_tree_main(args.rest)


def _bench_env(args: argparse.Namespace) -> int:
    from bench import bench_env

    return bench_env.main(["--quick"] if args.quick else [])


def _bench_lmt(args: argparse.Namespace) -> int:
    from bench import bench_lmt

    return bench_lmt.main(args.rest, prog="dockbench bench-lmt")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="dockbench", description=__doc__.split("\n")[0])
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("demo", help="one episode with the scripted controller; prints the outcome, writes a map")
    p.add_argument("--env", default="AsvDocking-v0")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", default="results/demo")
    p.set_defaults(func=_demo)
    p = sub.add_parser("train", help="train the PPO agent (arguments go to agents.train: dockbench train --help)",
                       add_help=False)
    p.add_argument("rest", nargs=argparse.REMAINDER)
    p.set_defaults(func=_train)
    for name, text in (("finetune-tree", "fine-tune a tree's leaf models with PPO (dockbench finetune-tree --help)"),
                       ("starts", "the fixed start sets (dockbench starts --help)"),
                       ("evaluate", "run a controller from a start set and score it (dockbench evaluate --help)"),
                       ("distill", "distil the policy into a linear model tree (dockbench distill --help)"),
                       ("matrix", "the benchmark matrix over tree settings (dockbench matrix --help)"),
                       ("benchmark", "the main job: Table I beside the paper (dockbench benchmark --help)"),
                       ("figures", "the paper's figures (dockbench figures --help)"),
                       ("compare-explainers", "LMT eq. 8 vs SHAP, LIME, IG (dockbench compare-explainers --help)"),
                       ("rules", "a tree on one page: rules and leaf equations in physical units, and its reach"),
                       ("export", "a tree as one C function or an ONNX model (dockbench export --help)"),
                       ("view", "an episode viewer page (HTML) from saved rollouts (dockbench view --help)"),
                       ("suite", "controllers on every variant's fixed starts, by level (dockbench suite --help)"),
                       ("shift", "surrogates beside their policy on every variant: fidelity, gaps, alarms by level")):
        sub.add_parser(name, help=text)
    p = sub.add_parser("bench-env", help="environment speed benchmark")
    p.add_argument("--quick", action="store_true")
    p.set_defaults(func=_bench_env)
    p = sub.add_parser("bench-lmt", help="linear model tree against its peers")
    p.add_argument("rest", nargs=argparse.REMAINDER)
    p.set_defaults(func=_bench_lmt)
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and argv[0] in RENAMED:
        print(f"dockbench {argv[0]} is now `dockbench {RENAMED[argv[0]]}`", file=sys.stderr)
        argv[0] = RENAMED[argv[0]]
    if argv and argv[0] in _FORWARDED:  # these own their argument parsers
        return int(_FORWARDED[argv[0]](argparse.Namespace(rest=argv[1:])) or 0)
    args = parser.parse_args(argv)
    return int(args.func(args) or 0)


def _forward(module: str):
    def run(args: argparse.Namespace) -> int:
        import importlib

        return importlib.import_module(module).main(args.rest)
    return run


_FORWARDED = {"train": _train, "finetune-tree": _finetune_tree, "bench-lmt": _bench_lmt,
              "starts": _forward("bench.starts"),
              "evaluate": _forward("bench.rollouts"), "distill": _forward("bench.distill"),
              "matrix": _forward("bench.matrix"), "benchmark": _forward("bench.table1"),
              "figures": _forward("bench.figures"), "compare-explainers": _forward("bench.explainers"),
              "rules": _forward("bench.rules"), "export": _forward("bench.export_tree"),
              "view": _forward("bench.viewer"), "suite": _forward("bench.suite"),
              "shift": _forward("bench.shift")}
#: Old subcommand names, still accepted: "explain" is the LMT's eq. 8 (``lmt``), not a command.
RENAMED = {"explain": "figures", "explainers": "compare-explainers"}


if __name__ == "__main__":
    sys.exit(main())
