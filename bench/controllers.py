"""Controllers from outside dockbench, scored like ours: what ``--policy`` and ``--tree`` accept.

``--policy SPEC`` (``dockbench evaluate``, ``benchmark``, ``distill``, ``matrix``), the
first rule that matches:

=======================  ==============================================================
``scripted``             the scripted baseline (``bench.scripted.ScriptedDockingController``)
``sb3:PATH``             a Stable-Baselines3 PPO zip (``agents.sb3_adapter.SB3Policy``,
                         deterministic actions; VecNormalize statistics saved beside it
                         as ``<stem>_vecnormalize.pkl`` or ``vecnormalize.pkl`` are applied)
``PATH.zip``             the same, by the suffix
an existing file         a dockbench policy file (``agents.load_policy``)
``MODULE:ATTR``          attribute ``ATTR`` of the importable module ``MODULE`` (dotted
                         names both: ``pkg.ctl:Pilot``, ``ctl:make.fast``); the current
                         folder is added at the end of ``sys.path``
``FILE.py:ATTR``         attribute ``ATTR`` of the Python file (relative to the current folder)
anything else            a dockbench policy file path (``agents.load_policy``)
=======================  ==============================================================

What ``ATTR`` may be, the first rule that applies:

1. a class: instantiated with no arguments; rule 2 or 4 must then apply to the instance;
2. an object with a callable ``predict``: ``actions = predict(obs)``, with
   ``deterministic=True`` where ``predict`` takes that keyword; a tuple result
   ``(actions, state)`` (Stable-Baselines3) counts by its first item;
3. a callable that can be called with no arguments (every parameter has a default, no
   ``*args``): a factory, called once; its result must be 2 or 4;
4. a callable taking one argument: the controller, ``actions = ATTR(obs)``.

The contract: ``obs`` is a float32 array (B, 9) (``envs.episodes.OBS_NAMES``), one row per
vessel, the rows from different episodes at different steps; the result has shape (B, 5)
(env action order f1 f2 f3 α1 α2), finite, in [-1, 1] after conversion to float32. A row's
action should depend on that row alone: the runner resets vessels at different times and
splits the starts over processes (``bench.rollouts.run``), so a controller with memory
across calls is not scored as it would drive alone.

``--tree SPEC`` (``dockbench evaluate``): a tree file (``lmt`` JSON, as before), or
``MODULE:ATTR`` / ``FILE.py:ATTR`` naming an object with ``predict(X)``, X (n, 9) float64
→ (n, 5) tree outputs, as ``lmt.LinearModelTree`` has (rules 1-3 above; a factory must
return such an object). Its outputs are normalised actions, or physical commands in
kN / deg where its ``output_names_`` are ``bench.rollouts.COMMAND_OUTPUTS`` or
``--target command`` says so; ``bench.rollouts.TreeController`` clips them to the
actuator range, as for a fitted tree.

Refused before any simulation, with ``ControllerError`` (a ValueError) naming the problem:
a spec that names no module, file or attribute; a module that fails to import (which one,
and the exception with its file and line); and a controller whose output on real
observations, the first ``PROBE_STARTS`` starts of the env's published start set as the
env observes them after a reset, has the wrong shape, is not finite or leaves [-1, 1].
The same checks hold on every later call. A loaded controller pickles as its spec (a
worker process loads it again, without the probe).
"""

from __future__ import annotations

import hashlib
import importlib
import importlib.util
import inspect
import os
import re
import sys
import traceback
from pathlib import Path

import numpy as np

OBS_DIM, ACT_DIM = 9, 5
#: Starts of the published set whose first observations probe a controller before any run.
PROBE_STARTS = 8
ALLOWED = "obs (B, 9) float32 → actions (B, 5), finite, in [-1, 1]"
GRAMMAR = ("a policy file, 'scripted', sb3:MODEL.zip (or MODEL.zip), MODULE:ATTR or FILE.py:ATTR "
           "(a callable obs (B, 9) → actions (B, 5) in [-1, 1], an object with predict(obs), "
           "or a zero-argument factory of either)")
_NAME = re.compile(r"[A-Za-z_]\w*(\.[A-Za-z_]\w*)*")


class ControllerError(ValueError):
    """A ``--policy`` / ``--tree`` spec that cannot be scored; the message names the problem."""


# ----------------------------------------------------------------------------- specs
def parse(spec: str) -> tuple[str, str, str | None]:
    """(kind, target, attr) of a ``--policy`` / ``--tree`` spec.

    kind: ``"scripted"``, ``"sb3"`` (target: the zip), ``"file"`` (a dockbench policy or tree
    file), ``"module"`` (target: a dotted module name) or ``"pyfile"`` (target: a .py path);
    attr: the dotted attribute for the last two, else None. ControllerError for a
    ``X:ATTR`` whose X is neither a module name nor a .py file, or whose ATTR is no name.
    """
    spec = str(spec)
    if spec == "scripted":
        return "scripted", spec, None
    if spec.startswith("sb3:"):
        return "sb3", spec[4:], None
    if spec.lower().endswith(".zip"):
        return "sb3", spec, None
    if Path(spec).is_file() or ":" not in spec:
        if spec.endswith(".py"):
            raise ControllerError(f"{spec!r} is a Python file without an attribute: write {spec}:NAME "
                                  "(NAME: the controller, predictor or factory in it)")
        return "file", spec, None
    where, attr = spec.rsplit(":", 1)
    if not _NAME.fullmatch(attr):
        raise ControllerError(f"{spec!r} is no file, and {attr!r} after its last ':' is not an attribute name "
                              "(MODULE:ATTR or FILE.py:ATTR, ATTR a Python name, dots allowed)")
    if where.endswith(".py"):
        return "pyfile", where, attr
    if _NAME.fullmatch(where):
        return "module", where, attr
    raise ControllerError(f"{spec!r} is no file, and {where!r} before its last ':' is neither a module name "
                          f"(pkg.module) nor a .py file; --policy takes {GRAMMAR}")


def is_external(spec) -> bool:
    """Whether ``spec`` names a controller from outside dockbench (sb3, MODULE:ATTR, FILE.py:ATTR),
    i.e. not ``scripted`` or a dockbench file. A malformed ``X:ATTR`` counts: ``load`` says why."""
    try:
        return parse(spec)[0] in ("sb3", "module", "pyfile")
    except ControllerError:
        return True


def import_module(kind: str, target: str, spec: str, option: str = "--policy"):
    """The module a ``module`` / ``pyfile`` spec names (ControllerError saying which failed and why)."""
    if kind == "pyfile":
        path = Path(target)
        if not path.is_file():
            raise ControllerError(f"{option} {spec!r}: no Python file {path} (looked in {Path.cwd()})")
        # A name of its own per file: two controllers called "controller.py" do not replace each other.
        name = "dockbench_user_" + re.sub(r"\W", "_", path.stem) + "_" + \
            hashlib.sha256(str(path.resolve()).encode()).hexdigest()[:8]
        module_spec = importlib.util.spec_from_file_location(name, path)
        module = importlib.util.module_from_spec(module_spec)
        sys.modules[name] = module  # as import does: dataclasses and pickling look the module up
        try:
            module_spec.loader.exec_module(module)
        except (Exception, SystemExit) as exc:
            sys.modules.pop(name, None)
            raise ControllerError(f"{option} {spec!r}: importing {path} failed: {_describe(exc, path)}") from None
        return module
    cwd = os.getcwd()
    if cwd not in sys.path and "" not in sys.path:
        # The folder the command runs in, last: `dockbench` (a console script) does not search it,
        # `python -m` does; installed packages of the same name still come first.
        sys.path.append(cwd)
    try:
        found = importlib.util.find_spec(target)
    except ModuleNotFoundError as exc:
        if exc.name and (target == exc.name or target.startswith(exc.name + ".")):
            raise ControllerError(f"{option} {spec!r}: no module named {exc.name!r} (not installed, not in "
                                  f"{cwd}); for a file write FILE.py:ATTR") from None
        raise ControllerError(f"{option} {spec!r}: importing module {target!r} failed: {_describe(exc)}") from None
    except (Exception, SystemExit) as exc:  # a parent package's __init__ failed
        raise ControllerError(f"{option} {spec!r}: importing module {target!r} failed: {_describe(exc)}") from None
    if found is None:
        raise ControllerError(f"{option} {spec!r}: no module named {target!r} (not installed, not in {cwd}); "
                              "for a file write FILE.py:ATTR")
    try:
        return importlib.import_module(target)
    except (Exception, SystemExit) as exc:
        raise ControllerError(f"{option} {spec!r}: importing module {target!r} ({found.origin}) failed: "
                              f"{_describe(exc, found.origin)}") from None


def _describe(exc: BaseException, source=None) -> str:
    """``Type: message (file, line N)``: the deepest frame in ``source`` (else the deepest frame)."""
    frames = traceback.extract_tb(exc.__traceback__)
    mine = [f for f in frames if source is not None and Path(f.filename).resolve() == Path(source).resolve()]
    where = (mine or frames)[-1:] if frames else []
    at = f" ({where[0].filename}, line {where[0].lineno})" if where else ""
    return f"{type(exc).__name__}: {exc}{at}"


def attribute(module, attr: str, spec: str, option: str = "--policy"):
    """``module``'s (dotted) attribute ``attr``; ControllerError listing the names there where it is missing."""
    where = getattr(module, "__file__", "?")
    obj = module
    owner = f"{where}" if module.__name__.startswith("dockbench_user_") else f"module {module.__name__!r} ({where})"
    for part in attr.split("."):
        if not hasattr(obj, part):
            names = sorted(n for n in dir(obj) if not n.startswith("_"))
            listed = ", ".join(names[:20]) + (" ..." if len(names) > 20 else "") if names else "no public names"
            raise ControllerError(f"{option} {spec!r}: {owner} has no attribute {part!r} (it has: {listed})")
        obj = getattr(obj, part)
        owner = repr(part)
    return obj


def _takes(fn) -> str:
    """``"none"`` (callable with no argument), ``"one"`` (with one positional), or ``"other"``."""
    try:
        sig = inspect.signature(fn)
    except (TypeError, ValueError):  # builtins and ufuncs without a signature: a controller
        return "one"
    if not any(p.kind is p.VAR_POSITIONAL for p in sig.parameters.values()):
        try:
            sig.bind()
            return "none"
        except TypeError:
            pass
    try:
        sig.bind(None)
        return "one"
    except TypeError:
        return "other"


def source_digest(kind: str, target: str, attr: str | None = None) -> str | None:
    """SHA-256 of what a spec loads (the .py file, the module's file, the zip and its VecNormalize
    file) and the attribute: a changed controller gets another run folder (``bench.table1``)."""
    paths = []
    if kind == "pyfile":
        paths = [Path(target)]
    elif kind == "module":
        try:
            found = importlib.util.find_spec(target)
        except Exception:  # the load reports it
            found = None
        if found is not None and found.origin and Path(found.origin).is_file():
            paths = [Path(found.origin)]
    elif kind == "sb3":
        paths = [Path(target)]
        try:
            from agents.sb3_adapter import vecnormalize_path
        except ImportError:
            vecnormalize_path = None
        if vecnormalize_path is not None and vecnormalize_path(target) is not None:
            paths.append(vecnormalize_path(target))
    h = hashlib.sha256(f"{kind}:{attr}".encode())
    for p in paths:
        if not p.is_file():
            return None
        h.update(p.read_bytes())
    return h.hexdigest()


def tag(spec: str) -> str:
    """A folder-name tag for a spec: its attribute (or file stem) and a digest of its source."""
    kind, target, attr = parse(spec)
    stem = attr.rsplit(".", 1)[-1] if attr else Path(target).stem
    digest = source_digest(kind, target, attr) or hashlib.sha256(spec.encode()).hexdigest()
    return f"{re.sub(r'[^A-Za-z0-9_.-]', '_', stem)}_{digest[:10]}"


# ----------------------------------------------------------------------------- wrappers
class Predictor:
    """``obj.predict`` as a controller: ``deterministic=True`` where it takes it, tuples → first item."""

    def __init__(self, obj):
        self.obj = obj
        try:
            params = inspect.signature(obj.predict).parameters
        except (TypeError, ValueError):
            params = {}
        self.deterministic = "deterministic" in params or any(p.kind is p.VAR_KEYWORD for p in params.values())

    def __call__(self, obs):
        out = self.obj.predict(obs, deterministic=True) if self.deterministic else self.obj.predict(obs)
        return out[0] if isinstance(out, tuple) else out


def check_actions(a, n: int, who: str) -> np.ndarray:
    """``a`` as float32 (n, 5) actions, or ControllerError naming ``who`` and what is wrong."""
    if isinstance(a, tuple):
        raise ControllerError(f"{who} returned a tuple of {len(a)}, not an array; a controller maps {ALLOWED}")
    try:
        x = np.asarray(a, dtype=np.float32)
    except (TypeError, ValueError) as exc:
        raise ControllerError(f"{who} returned {type(a).__name__}, not an array of numbers ({exc}); "
                              f"a controller maps {ALLOWED}") from None
    if x.shape != (n, ACT_DIM):
        raise ControllerError(f"{who} returned actions of shape {x.shape} for observations of shape "
                              f"({n}, {OBS_DIM}); a controller maps {ALLOWED}")
    bad = ~np.isfinite(x)
    if bad.any():
        rows = np.flatnonzero(bad.any(axis=1))
        raise ControllerError(f"{who} returned NaN or infinite actions (in rows {rows[:10].tolist()} of {n}); "
                              f"actions must be finite, in [-1, 1]")
    out = np.abs(x) > 1.0
    if out.any():
        r, c = np.argwhere(out)[0]
        name = ("f1", "f2", "f3", "alpha1", "alpha2")[c]
        raise ControllerError(f"{who} returned actions outside the allowed range [-1, 1]: min {x.min():.4g}, max "
                              f"{x.max():.4g} (first at row {r}: {name} = {x[r, c]:.4g}); clip them, or scale them "
                              "to the normalised actuator range")
    return x


class ExternalController:
    """A controller from a spec, checked on every call (``check_actions``); pickles as its spec
    (``portable``: with absolute paths, and the folder a module was found in, so that a worker
    process started elsewhere finds it too)."""

    def __init__(self, fn, spec: str, env_id: str, kind: str, portable: tuple[str, str | None] | None = None):
        self.fn, self.spec, self.env_id, self.kind = fn, spec, env_id, kind
        self.portable = portable or (spec, None)

    def __call__(self, obs) -> np.ndarray:
        x = np.asarray(obs)
        if x.ndim == 1:  # one observation (9,) → one action (5,), through the batched contract
            return check_actions(self.fn(x[None]), 1, f"--policy {self.spec!r}")[0]
        return check_actions(self.fn(obs), len(x), f"--policy {self.spec!r}")

    def __reduce__(self):
        return (load_controller, (self.portable[0], self.env_id, False, self.portable[1]))

    def __repr__(self) -> str:
        return f"ExternalController({self.spec!r}, {self.kind})"


class CheckedTree:
    """A tree-like object from a spec: ``predict`` checked for (n, 5) finite outputs; its other
    attributes (``output_names_``, ``n_features_in_``, ...) are the object's. Pickles as its spec."""

    def __init__(self, obj, spec: str, portable: tuple[str, str | None] | None = None):
        self.obj, self.spec = obj, spec
        self.portable = portable or (spec, None)

    def predict(self, X):
        X = np.asarray(X)
        y = self.obj.predict(X)
        try:
            out = np.asarray(y, dtype=np.float64)
        except (TypeError, ValueError) as exc:
            raise ControllerError(f"--tree {self.spec!r}: predict returned {type(y).__name__}, not an array of "
                                  f"numbers ({exc}); a tree maps X (n, 9) to outputs (n, 5)") from None
        if out.shape != (len(X), ACT_DIM):
            raise ControllerError(f"--tree {self.spec!r}: predict returned shape {out.shape} for X of shape "
                                  f"{X.shape}; a tree maps X (n, 9) to outputs (n, 5)")
        if not np.all(np.isfinite(out)):
            raise ControllerError(f"--tree {self.spec!r}: predict returned NaN or infinite outputs; they must be "
                                  "finite (normalised actions, or kN / deg commands with --target command)")
        return out

    def __getattr__(self, name):
        if name in ("obj", "spec", "portable") or name.startswith("__"):
            raise AttributeError(name)
        return getattr(self.obj, name)

    def __reduce__(self):
        return (load_tree_object, self.portable)


# ----------------------------------------------------------------------------- loading
def _resolve(obj, spec: str, *, tree: bool = False, option: str = "--policy"):
    """(callable or predict object, ``"predict"`` | ``"callable"``) by the rules of the module docstring."""
    made = ""
    if inspect.isclass(obj):
        try:
            obj = obj()
        except Exception as exc:
            raise ControllerError(f"{option} {spec!r} is a class; instantiating it with no arguments raised "
                                  f"{_describe(exc)}") from None
        made = " (an instance of the class)"
    elif not callable(getattr(obj, "predict", None)) and callable(obj) and _takes(obj) == "none":
        try:
            obj = obj()
        except Exception as exc:
            raise ControllerError(f"{option} {spec!r} is a factory (it takes no arguments); calling it raised "
                                  f"{_describe(exc)}") from None
        made = " (what its factory returned)"
    if callable(getattr(obj, "predict", None)) and not inspect.isclass(obj):
        return obj, "predict"
    if not tree and callable(obj) and not inspect.isclass(obj) and _takes(obj) == "one":
        return obj, "callable"
    got = type(obj).__name__
    got = ("an " if got[:1].lower() in "aeiou" else "a ") + got
    if callable(obj) and not inspect.isclass(obj):
        try:
            got += f" taking {inspect.signature(obj)}"
        except (TypeError, ValueError):
            pass
    want = "an object with predict(X) returning (n, 5) outputs" if tree else \
        f"a controller ({ALLOWED}) or an object with predict(obs)"
    if not made:
        want += ", or a class or zero-argument factory of " + ("one" if tree else "either")
    raise ControllerError(f"{option} {spec!r}{made} is {got}, not {want}")


def probe_observations(env_id: str, n: int = PROBE_STARTS) -> np.ndarray:
    """(n, 9) float32: the first observations of the first ``n`` starts of ``env_id``'s published
    start set (a reset of the batched env, no step); the env's own draws where it has no set."""
    key = (env_id, n)
    if key not in _PROBES:
        import envs
        from envs.batched import AsvDockingVectorEnv
        from gymnasium.vector import AutoresetMode

        from bench import starts as starts_lib

        if env_id not in envs.VARIANTS:
            raise ControllerError(f"unknown env id {env_id!r}; known: {sorted(envs.VARIANTS)}")
        try:
            sset = starts_lib.load(env_id, check_config=False)
            kwargs, starts = sset.env_kwargs, list(sset.starts[:n])
        except ValueError:
            kwargs, starts = dict(envs.VARIANTS[env_id]), None
        vec = AsvDockingVectorEnv(n, autoreset_mode=AutoresetMode.DISABLED, **kwargs)
        try:
            obs, _ = vec.reset(seed=0) if starts is None else vec.reset(options={"starts": starts})
        finally:
            vec.close()
        _PROBES[key] = np.asarray(obs, dtype=np.float32)
    return _PROBES[key].copy()


_PROBES: dict = {}


def probe(controller, spec: str, env_id: str, option: str = "--policy") -> None:
    """Call ``controller`` on real observations of ``env_id`` (a batch, and one row): ControllerError
    naming the problem unless it returns finite (B, 5) actions in [-1, 1] for both."""
    obs = probe_observations(env_id)
    for batch in (obs, obs[:1]):
        on = f"{len(batch)} observation{'s' if len(batch) > 1 else ''} from the {env_id} start set"
        try:
            check_actions(controller(batch.copy()), len(batch), f"{option} {spec!r}")
        except ControllerError as exc:
            raise ControllerError(f"{exc} (probed on {on}, before any run)") from None
        except Exception as exc:
            raise ControllerError(f"{option} {spec!r} raised {_describe(exc)} when called on {on} (shape "
                                  f"{batch.shape}, float32), before any run; a controller maps {ALLOWED}") from None


def portable(kind: str, target: str, attr: str | None, spec: str) -> tuple[str, str | None]:
    """(spec with absolute paths, folder to search for a module or None): the same controller from
    another working directory (a worker process)."""
    if kind == "pyfile":
        return f"{Path(target).resolve()}:{attr}", None
    if kind == "sb3":
        return f"sb3:{Path(target).resolve()}", None
    if kind == "module":
        return spec, os.getcwd()
    return spec, None


def load_controller(spec: str, env_id: str = "AsvDocking-v0", probe_it: bool = True,
                    search: str | None = None) -> ExternalController:
    """The controller an external ``--policy`` spec names (``sb3``, ``MODULE:ATTR``, ``FILE.py:ATTR``),
    probed on real observations of ``env_id`` unless ``probe_it`` is False; ``search``: a folder to
    add at the end of ``sys.path`` first."""
    if search is not None and search not in sys.path:
        sys.path.append(search)
    return load(spec, env_id, probe_it=probe_it)[0]


def load(spec: str, env_id: str = "AsvDocking-v0", probe_it: bool = True) -> tuple[ExternalController, dict]:
    """(controller, info) for an external ``--policy`` spec; ControllerError naming the problem.

    info: ``policy`` (the spec), ``env_id`` (None: the spec does not say), ``kind`` (``sb3``,
    ``predict`` or ``callable``), ``source_sha256``; for sb3, the model and VecNormalize paths."""
    try:
        kind, target, attr = parse(spec)
    except ControllerError as exc:
        raise ControllerError(f"--policy {exc}") from None
    info = {"policy": str(spec), "env_id": None, "frames": None, "policy_git_revision": None}
    if kind == "sb3":
        try:
            from agents.sb3_adapter import SB3Policy
        except ImportError as exc:
            raise ControllerError(f"--policy {spec!r} needs stable-baselines3, which does not import ({exc}); "
                                  "install it with pip install -e '.[bench]'") from None
        if not Path(target).is_file():
            raise ControllerError(f"--policy {spec!r}: no SB3 model file {target} (from {Path.cwd()})")
        try:
            fn = SB3Policy(target)
        except ValueError as exc:
            raise ControllerError(f"--policy {spec!r}: {exc}") from None
        info.update(kind="sb3", sb3_model=fn.info["path"], sb3_vecnormalize=fn.info["vecnormalize"])
    elif kind in ("module", "pyfile"):
        module = import_module(kind, target, spec)
        fn, how = _resolve(attribute(module, attr, spec), spec)
        if how == "predict":
            fn = Predictor(fn)
        info.update(kind=how, source=getattr(module, "__file__", None))
    else:
        raise ControllerError(f"--policy {spec!r} is not an external controller spec; --policy takes {GRAMMAR}")
    info["source_sha256"] = source_digest(kind, target, attr)
    ctl = ExternalController(fn, str(spec), env_id, info["kind"], portable(kind, target, attr, str(spec)))
    if probe_it:
        probe(ctl, str(spec), env_id)
    return ctl, info


def load_tree_object(spec: str, search: str | None = None) -> CheckedTree:
    """The tree-like object a ``MODULE:ATTR`` / ``FILE.py:ATTR`` ``--tree`` spec names, checked on each
    predict; ``search``: a folder to add at the end of ``sys.path`` first."""
    if search is not None and search not in sys.path:
        sys.path.append(search)
    try:
        kind, target, attr = parse(spec)
    except ControllerError as exc:
        raise ControllerError(f"--tree {exc}") from None
    if kind not in ("module", "pyfile"):
        raise ControllerError(f"--tree {spec!r} is not MODULE:ATTR or FILE.py:ATTR")
    module = import_module(kind, target, spec, option="--tree")
    obj, _ = _resolve(attribute(module, attr, spec, option="--tree"), spec, tree=True, option="--tree")
    return CheckedTree(obj, str(spec), portable(kind, target, attr, str(spec)))


def tree_controller(spec: str, target: str | None = None, env_id: str = "AsvDocking-v0"):
    """``bench.rollouts.TreeController`` for a ``--tree`` spec: a tree file (``rollouts.load_tree``) or an
    object from ``MODULE:ATTR`` / ``FILE.py:ATTR``, probed on real observations of ``env_id``."""
    from bench import rollouts

    try:
        kind = parse(spec)[0]
    except ControllerError as exc:
        raise ControllerError(f"--tree {exc}") from None
    if kind not in ("module", "pyfile"):
        return rollouts.TreeController(rollouts.load_tree(spec), target)
    obj = load_tree_object(spec)
    try:
        ctl = rollouts.TreeController(obj, target, name=str(spec))
    except ValueError as exc:
        raise ControllerError(f"--tree {spec!r}: {exc}") from None
    obs = probe_observations(env_id)
    for batch in (obs, obs[:1]):
        on = f"{len(batch)} observation{'s' if len(batch) > 1 else ''} from the {env_id} start set"
        try:
            ctl(batch)
        except ControllerError as exc:
            raise ControllerError(f"{exc} (probed on {on}, before any run)") from None
        except Exception as exc:
            raise ControllerError(f"--tree {spec!r}: predict raised {_describe(exc)} on {on}, before any run; a "
                                  "tree maps X (n, 9) float64 to outputs (n, 5)") from None
    return ctl
