"""The training command: ``python -m agents.train`` / ``dockbench train`` (``main(argv)``).

It turns the command line into a config and a run directory and runs an
``agents.trainer.Trainer`` there. The defaults (``agents.config``) are the shipped
policy's recipe.

Usage::

    python -m agents.train [--quick] [--config FILE.json] [--out RUN_DIR] [group.field=value ...]
    python -m agents.train --resume RUN_DIR [--checkpoint FILE] [collector.total_frames=N]

Leaf fine-tuning of a linear model tree (``finetune_tree_main``, ``dockbench finetune-tree``;
``agents.tree_actor``): the same run with the tree as the actor, ``checkpoint.init_tree`` and
``checkpoint.obs_norm_policy`` set from TREE and --policy, env.env_id the policy's::

    dockbench finetune-tree TREE.json --policy POLICY.pt [--out RUN_DIR] [group.field=value ...]
    dockbench finetune-tree --resume RUN_DIR [collector.total_frames=N]

A new run's config: the defaults (``--quick``: the smoke test's), then the JSON file's
fields, then the overrides. A resumed run takes its checkpoint's config; only
``RESUME_OVERRIDES`` may change it.

Run dir: ``config.json`` (resolved; its ``resolved`` section holds what the run chose
at start, e.g. whether bf16 autocast ran), ``provenance.json`` (``provenance_resume.json``
for a resumed run), ``progress.csv``, ``tb/`` (TensorBoard), ``checkpoints/``,
``eval_starts.json``, ``policy.pt`` (latest evaluated), ``policies/`` (every evaluated
one), ``best_policy.pt``, ``curve.png``; a tree run writes ``tree.json``, ``trees/`` and
``best_tree.json`` in place of the policy files.

Threads: ``OMP_WAIT_POLICY=PASSIVE`` is set before torch is imported (on shared cores
torch's busy-waiting threads collapse), with a short spin for the learner's parallel ops
(``common.threads.learner_wait``); ``collector.threads`` torch threads while
collecting, ``optim.threads`` while optimising (``agents.device``).
"""

from __future__ import annotations

import os

from common.memory import keep_freed_memory
from common.threads import learner_wait, passive_wait

learner_wait()  # before torch is imported: they count only then
passive_wait()

import argparse  # noqa: E402
import datetime as _dt  # noqa: E402
import json  # noqa: E402
import sys  # noqa: E402
from pathlib import Path  # noqa: E402

from . import checkpoint as ckpt_lib  # noqa: E402
from .config import TrainConfig, quick_config, read_config_file  # noqa: E402
# Re-exported: callers import these from agents.train (bench.bench_ppo, dockbench train).
from .device import cpu_bf16_capabilities, resolve_autocast_bf16  # noqa: E402,F401
from .trainer import Trainer  # noqa: E402

__all__ = ["main", "finetune_tree_main", "resolve_config", "resume_config", "RESUME_OVERRIDES", "Trainer",
           "cpu_bf16_capabilities", "resolve_autocast_bf16"]

#: What ``--resume`` may override: the run's length, logging and checkpointing, and the std
#: schedule (a continuation with a lower exploration noise); anything else would make the
#: continued run another recipe.
RESUME_OVERRIDES = frozenset({"collector.total_frames", "logging.progress_bar", "logging.eval_every_frames",
                              "checkpoint.every_frames", "checkpoint.keep", "loss.std_anneal_start",
                              "loss.std_anneal_frames", "loss.final_log_std"})


def resolve_config(quick: bool = False, config_file: str | None = None, overrides: list[str] = ()) -> TrainConfig:
    """Defaults (or ``--quick``'s), then the JSON file's fields, then ``group.field=value`` overrides."""
    cfg = quick_config() if quick else TrainConfig()
    if config_file:
        given = read_config_file(config_file)
        if not isinstance(given, dict):
            raise ValueError(f"config file {config_file} must hold a JSON object")
        cfg = TrainConfig.from_dict(_merge(cfg.to_dict(), given))
    return cfg.override(list(overrides)).validate()


def resume_config(saved: dict, overrides: list[str]) -> TrainConfig:
    """A checkpoint's config with ``overrides``; SystemExit for one outside ``RESUME_OVERRIDES``."""
    cfg = TrainConfig.from_dict(saved)
    changed = cfg.override(overrides) if overrides else cfg
    for item in overrides:
        if item.split("=", 1)[0] not in RESUME_OVERRIDES:
            raise SystemExit(f"on --resume only {sorted(RESUME_OVERRIDES)} may be overridden, got {item!r}")
    return changed.validate()


def _merge(base: dict, new: dict) -> dict:
    # Nested groups merge field by field; env.kwargs and env.task are replaced whole (a file
    # that sets them says the whole of them).
    out = dict(base)
    for k, v in new.items():
        out[k] = _merge(base[k], v) if isinstance(v, dict) and isinstance(base.get(k), dict) and k not in ("kwargs", "task") else v
    return out


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="dockbench train", description="Train the PPO docking agent (TorchRL).")
    p.add_argument("--quick", action="store_true", help="a few thousand frames end to end (smoke test)")
    p.add_argument("--config", help="JSON config file (TrainConfig.to_dict layout; missing fields = defaults)")
    p.add_argument("--out", help="run directory (default runs/ppo-<UTC time>-seed<seed>)")
    p.add_argument("--resume", metavar="RUN_DIR", help="continue RUN_DIR from its latest checkpoint")
    p.add_argument("--checkpoint", metavar="FILE", help="with --resume: this checkpoint instead of the latest")
    p.add_argument("overrides", nargs="*", help="group.field=value, e.g. optim.lr=1e-4 collector.total_frames=6e6")
    return p


def _new_run_dir(out: str | None, cfg: TrainConfig) -> Path:
    """``--out``, else ``runs/ppo-<UTC time>-seed<seed>`` (``tree-`` for leaf fine-tuning); one
    that holds checkpoints is refused."""
    stamp = _dt.datetime.now(_dt.timezone.utc).strftime("%Y%m%d-%H%M%S")
    kind = "tree" if cfg.checkpoint.init_tree else "ppo"
    run_dir = Path(out) if out else Path("runs") / f"{kind}-{stamp}-seed{cfg.seed}"
    if (run_dir / "checkpoints").exists() and ckpt_lib.list_checkpoints(run_dir):
        raise SystemExit(f"{run_dir} already holds checkpoints; use --resume {run_dir} or another --out")
    return run_dir


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    keep_freed_memory()  # the learner's activations are the same sizes batch after batch (common.memory)
    words = ["dockbench", "train", *(sys.argv[1:] if argv is None else argv)]
    if args.resume:
        return _resume(args, words)
    cfg = resolve_config(args.quick, args.config, args.overrides)
    return _execute(cfg, _new_run_dir(args.out, cfg), None, words)


def _resume(args: argparse.Namespace, words: list[str]) -> int:
    run_dir = Path(args.resume)
    if args.quick or args.config:
        raise SystemExit("--resume takes the run's own config.json; only overrides may change it "
                         "(e.g. collector.total_frames=...)")
    if args.checkpoint:
        path, sha = Path(args.checkpoint), None
    else:
        path, sha = ckpt_lib.latest_checkpoint(run_dir)
    try:
        payload = ckpt_lib.load_checkpoint(path, sha)
    except ckpt_lib.CorruptCheckpointError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    return _execute(resume_config(payload["config"], args.overrides), run_dir, payload, words)


def _execute(cfg: TrainConfig, run_dir: Path, payload: dict | None, words: list[str]) -> int:
    """Train ``cfg`` in ``run_dir`` (from ``payload``, a checkpoint, if given) with the trainer
    the config asks for: ``agents.tree_actor.TreeTrainer`` with ``checkpoint.init_tree``."""
    import shlex

    from common.io import write_json
    from common.provenance import provenance

    command = " ".join(shlex.quote(a) for a in words)
    trainer_class = Trainer
    if cfg.checkpoint.init_tree:
        from .tree_actor import TreeTrainer, load_tree_inputs

        trainer_class = TreeTrainer
        if payload is None:
            load_tree_inputs(cfg)  # a bad tree or policy file is refused before the run dir exists
    run_dir.mkdir(parents=True, exist_ok=True)
    # The revision before the trainer is built (tens of seconds): the code this process imported,
    # not an edit of the checkout made while it starts.
    prov = provenance(words, torch_threads={"collect": cfg.collector.threads, "optimise": cfg.optim.threads},
                      omp_wait_policy=os.environ.get("OMP_WAIT_POLICY"))
    trainer = trainer_class(cfg, run_dir, payload, command=command)
    try:
        write_json(run_dir / "config.json", trainer.saved_config())
        prov["autocast_bf16"] = trainer.autocast_bf16
        write_json(run_dir / ("provenance_resume.json" if payload else "provenance.json"), prov)
        result = trainer.run(resumed=payload is not None)
    finally:
        trainer.close()
    print(json.dumps({"run_dir": str(run_dir), **result}, default=float))
    return 0


#: Set by ``finetune-tree`` itself (TREE, --policy), never by an override.
_FINETUNE_FIELDS = ("checkpoint.init_tree", "checkpoint.obs_norm_policy")


def _finetune_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="dockbench finetune-tree",
        description="Fine-tune a linear model tree's leaf models with PPO on the task's return: the splits "
                    "stay, the leaves' linear models train (agents.tree_actor). Writes tree.json in the run "
                    "directory (and the usual run files); resume with --resume RUN_DIR.")
    p.add_argument("tree", nargs="?", help="tree file (lmt JSON) of normalised actions, 9 observations -> 5 outputs")
    p.add_argument("--policy", help="policy file whose observation normaliser (the critic's inputs) and env id "
                                    "the run takes, e.g. the policy the tree was distilled from")
    p.add_argument("--quick", action="store_true", help="a few thousand frames end to end (smoke test)")
    p.add_argument("--config", help="JSON config file (TrainConfig.to_dict layout; missing fields = defaults)")
    p.add_argument("--out", help="run directory (default runs/tree-<UTC time>-seed<seed>)")
    p.add_argument("--resume", metavar="RUN_DIR", help="continue RUN_DIR from its latest checkpoint")
    p.add_argument("--checkpoint", metavar="FILE", help="with --resume: this checkpoint instead of the latest")
    p.add_argument("overrides", nargs="*", help="group.field=value, e.g. collector.total_frames=2e6 "
                                                "checkpoint.critic_warmup_batches=10")
    return p


def finetune_tree_main(argv: list[str] | None = None) -> int:
    """``dockbench finetune-tree TREE --policy POLICY [--out DIR] [--quick] [--config F] [overrides]``,
    or ``--resume RUN_DIR [overrides]`` (as ``dockbench train --resume``)."""
    from .policy import load_policy

    p = _finetune_parser()
    args = p.parse_intermixed_args(argv)
    words = ["dockbench", "finetune-tree", *(sys.argv[1:] if argv is None else argv)]
    if args.tree is not None and "=" in args.tree:  # argparse gives the first override to TREE
        args.tree, args.overrides = None, [args.tree, *args.overrides]
    if args.resume:
        if args.tree or args.policy:
            raise SystemExit("--resume takes the run's tree and normaliser from its checkpoint; give only overrides")
        return _resume(args, words)
    if not args.tree or not args.policy:
        p.error("a new run needs TREE and --policy")
    for item in args.overrides:
        if item.split("=", 1)[0] in _FINETUNE_FIELDS:
            raise SystemExit(f"{item!r}: finetune-tree sets {list(_FINETUNE_FIELDS)} from TREE and --policy")
    try:
        env_id = load_policy(args.policy).info["env_id"]
    except (FileNotFoundError, ValueError) as exc:
        raise ValueError(f"--policy {args.policy}: {exc}") from None
    cfg = resolve_config(args.quick, args.config, [f"env.env_id={json.dumps(env_id)}", *args.overrides])
    cfg.checkpoint.init_tree, cfg.checkpoint.obs_norm_policy = str(args.tree), str(args.policy)
    cfg.validate()
    return _execute(cfg, _new_run_dir(args.out, cfg), None, words)


if __name__ == "__main__":
    sys.exit(main())
