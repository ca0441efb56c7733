#!/usr/bin/env python
"""Contract check: r2dist's use of vLLM against the real vLLM 0.34 package, on CPU.

Run it with the interpreter of the import-only vLLM environment that
``tools/make_vllm_api_env.sh`` builds (no GPU, no engine is ever started)::

    .venv-vllm-api/bin/python tools/check_vllm_api.py [--extra-llm-kwarg NAME ...]

What it checks, all found from r2dist's own source and objects, not from a list
kept by hand:

1. Names. Every ``import vllm...`` / ``from vllm... import X`` in any file under
   ``r2dist/`` (parsed with ``ast``), every attribute chain on a vLLM module
   object (``vllm.LLM`` where ``vllm`` came from ``import vllm`` or from a
   function that returns it, such as ``import_vllm()``), and every attribute of
   an object r2dist keeps from vLLM (``self.llm = vllm.LLM(...)`` then
   ``self.llm.generate``): each module imports and each name resolves.
2. Calls, statically. Every call of such a name or method is bound with
   ``inspect.signature(...).bind``: each keyword is a parameter, the positional
   count fits (``bind_partial`` when the call spreads ``*args``/``**kwargs``).
3. Calls, for real, where r2dist builds keyword dicts: ``llm_kwargs`` (for the
   recipes grpo_7b, grpo_7b_split, grpo_3b, sft_7b; every key a parameter of
   ``LLM.__init__`` or of ``EngineArgs``, and ``EngineArgs(**kwargs)``,
   ``WeightTransferConfig(**kwargs["weight_transfer_config"])`` built, the
   backend registered on both sides), ``sampling_kwargs`` (``SamplingParams``
   fields, and built), ``trainer_init_info`` (the IPC and NCCL trainer init
   infos built), the ``VLLMWeightSyncClient`` protocol against r2dist's
   ``RolloutClient``, and ``Zero3Source`` as a real ``WeightSource``.

Output: one line per check (``ok   ...`` or ``FAIL ...: reason``), then a JSON
summary as the very last line; exit status 0 when nothing failed, else 1.
``--extra-llm-kwarg NAME`` injects a bogus keyword into the ``llm_kwargs``
result (to show that the check can fail).
"""

from __future__ import annotations

import argparse
import ast
import dataclasses
import importlib
import inspect
import json
import os
import sys
import tempfile
import time
import traceback
import typing
from collections.abc import Callable, Iterator
from functools import cached_property
from pathlib import Path
from typing import Any

T0 = time.monotonic()
REPO = Path(__file__).resolve().parent.parent
PACKAGE = REPO / "r2dist"
# r2dist from this checkout, never an installed copy (the venv has none).
sys.path.insert(0, str(REPO))
os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("TRANSFORMERS_OFFLINE", "1")
os.environ.setdefault("VLLM_LOGGING_LEVEL", "WARNING")

RECIPES = ("grpo_7b", "grpo_7b_split", "grpo_3b", "sft_7b")


# ----------------------------------------------------------------------- report


class Report:
    def __init__(self) -> None:
        self.checked = 0
        self.failures: list[str] = []

    def ok(self, what: str, note: str = "") -> None:
        self.checked += 1
        print(f"ok   {what}" + (f"  [{note}]" if note else ""), flush=True)

    def fail(self, what: str, reason: str) -> None:
        self.checked += 1
        self.failures.append(f"{what}: {reason}")
        print(f"FAIL {what}: {reason}", flush=True)

    def note(self, text: str) -> None:
        print(f"note {text}", flush=True)

    def check(self, what: str, fn: Callable[[], str | None]) -> bool:
        """Run ``fn``: it returns a note (ok) or raises (FAIL, with the reason)."""
        try:
            note = fn()
        except CheckError as exc:
            self.fail(what, str(exc))
            return False
        except Exception as exc:  # noqa: BLE001 - every error is a reported failure
            self.fail(what, _describe(exc))
            return False
        self.ok(what, note or "")
        return True


class CheckError(Exception):
    """A contract mismatch (the message is the reason)."""


def _describe(exc: BaseException) -> str:
    if (
        isinstance(exc, ModuleNotFoundError)
        and exc.name
        and not exc.name.startswith(("r2dist", "vllm"))
    ):
        return (
            f"missing dependency {exc.name!r} in this environment ({exc}); "
            "it is not part of vLLM's requirements"
        )
    frame = traceback.extract_tb(exc.__traceback__)[-1] if exc.__traceback__ else None
    where = f" (at {Path(frame.filename).name}:{frame.lineno})" if frame else ""
    return f"{type(exc).__name__}: {exc}{where}"


def _rel(path: Path) -> str:
    try:
        return str(path.relative_to(REPO))
    except ValueError:
        return str(path)


# ------------------------------------------------------------ ast: r2dist's uses


@dataclasses.dataclass
class Ref:
    """A vLLM object as r2dist's source reaches it."""

    path: str  # dotted: "vllm.LLM", "vllm.distributed.weight_transfer.ParamMeta"
    instance: bool = False  # an instance of ``path`` (self.llm = vllm.LLM(...))
    method: str | None = None  # an attribute of that instance


@dataclasses.dataclass
class CallSite:
    ref: Ref
    npos: int
    keywords: tuple[str, ...]
    star: bool  # *args in the call
    dstar: bool  # **kwargs in the call
    where: str


@dataclasses.dataclass
class Uses:
    modules: dict[str, list[str]] = dataclasses.field(default_factory=dict)  # import vllm.x
    names: dict[str, list[str]] = dataclasses.field(default_factory=dict)  # vllm.x.Y
    methods: dict[tuple[str, str], list[str]] = dataclasses.field(default_factory=dict)
    calls: list[CallSite] = dataclasses.field(default_factory=list)
    subclasses: list[tuple[str, str, str]] = dataclasses.field(default_factory=list)


def _is_vllm(module: str | None) -> bool:
    return module is not None and (module == "vllm" or module.startswith("vllm."))


class FileScan:
    """The vLLM references of one r2dist module (flow-insensitive, per file)."""

    def __init__(self, path: Path, tree: ast.Module, uses: Uses):
        self.file = _rel(path)
        self.tree = tree
        self.uses = uses
        self.names: dict[str, str] = {}  # local name -> dotted vLLM path
        self.factories: dict[str, str] = {}  # function name -> vLLM module it returns
        self.self_attrs: dict[str, Ref] = {}  # self.<attr> -> what it holds

    def at(self, node: ast.AST) -> str:
        return f"{self.file}:{getattr(node, 'lineno', '?')}"

    def run(self) -> None:
        self._imports()
        self._factories()
        self._assignments()
        self._references()

    def _imports(self) -> None:
        for node in ast.walk(self.tree):
            if isinstance(node, ast.Import):
                for alias in node.names:
                    if not _is_vllm(alias.name):
                        continue
                    self.uses.modules.setdefault(alias.name, []).append(self.at(node))
                    if alias.asname:
                        self.names[alias.asname] = alias.name
                    else:
                        self.names["vllm"] = "vllm"
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and _is_vllm(node.module):
                self.uses.modules.setdefault(node.module, []).append(self.at(node))
                for alias in node.names:
                    if alias.name == "*":
                        continue
                    dotted = f"{node.module}.{alias.name}"
                    self.names[alias.asname or alias.name] = dotted
                    self.uses.names.setdefault(dotted, []).append(self.at(node))
        # A variable named ``vllm`` is taken to be the vLLM module.
        if "vllm" not in self.names and any(
            isinstance(n, ast.Name) and n.id == "vllm" for n in ast.walk(self.tree)
        ):
            self.names["vllm"] = "vllm"

    def _factories(self) -> None:
        """Functions such as ``import_vllm()`` that import vLLM and return the module."""
        for fn in ast.walk(self.tree):
            if not isinstance(fn, ast.FunctionDef | ast.AsyncFunctionDef):
                continue
            local: dict[str, str] = {}
            for node in ast.walk(fn):
                if isinstance(node, ast.Import):
                    for alias in node.names:
                        if _is_vllm(alias.name):
                            if alias.asname:
                                local[alias.asname] = alias.name
                            else:
                                local["vllm"] = "vllm"
            for node in ast.walk(fn):
                if (
                    isinstance(node, ast.Return)
                    and isinstance(node.value, ast.Name)
                    and node.value.id in local
                ):
                    self.factories[fn.name] = local[node.value.id]

    def _assignments(self) -> None:
        # Two rounds, so that ``x = import_vllm()`` is known before ``self.a = x.A``.
        for _ in range(2):
            for node in ast.walk(self.tree):
                if not isinstance(node, ast.Assign | ast.AnnAssign) or node.value is None:
                    continue
                targets = node.targets if isinstance(node, ast.Assign) else [node.target]
                value = node.value
                held: Ref | None = None
                if (
                    isinstance(value, ast.Call)
                    and isinstance(value.func, ast.Name)
                    and value.func.id in self.factories
                ):
                    held = Ref(self.factories[value.func.id])
                elif isinstance(value, ast.Call):
                    made = self.resolve(value.func)
                    if made is not None and not made.instance:
                        held = Ref(made.path, instance=True)
                else:
                    held = self.resolve(value)
                if held is None:
                    continue
                for t in targets:
                    if isinstance(t, ast.Name) and not held.instance:
                        self.names[t.id] = held.path
                    elif (
                        isinstance(t, ast.Attribute)
                        and isinstance(t.value, ast.Name)
                        and t.value.id == "self"
                    ):
                        self.self_attrs[t.attr] = held

    def resolve(self, node: ast.AST) -> Ref | None:
        if isinstance(node, ast.Name):
            return Ref(self.names[node.id]) if node.id in self.names else None
        if isinstance(node, ast.Attribute):
            if isinstance(node.value, ast.Name) and node.value.id == "self":
                return self.self_attrs.get(node.attr)
            base = self.resolve(node.value)
            if base is None or base.method is not None:
                return None
            if base.instance:
                return Ref(base.path, instance=True, method=node.attr)
            return Ref(f"{base.path}.{node.attr}")
        return None

    def _references(self) -> None:
        # An attribute chain is recorded once, as its longest part that resolves.
        parent: dict[int, ast.AST] = {}
        for node in ast.walk(self.tree):
            for child in ast.iter_child_nodes(node):
                parent[id(child)] = node
        for node in ast.walk(self.tree):
            if isinstance(node, ast.ClassDef):
                for base in node.bases:
                    ref = self.resolve(base)
                    if ref is not None and not ref.instance:
                        self.uses.subclasses.append((node.name, ref.path, self.at(node)))
            if isinstance(node, ast.Attribute):
                ref = self.resolve(node)
                up = parent.get(id(node))
                if isinstance(up, ast.Attribute) and self.resolve(up) is not None:
                    continue
                if ref is not None and not (
                    isinstance(node.value, ast.Name)
                    and node.value.id == "self"
                    and ref.method is None
                ):
                    self._record(ref, node)
            if isinstance(node, ast.Call):
                ref = self.resolve(node.func)
                if ref is None or (ref.instance and ref.method is None):
                    continue
                self.uses.calls.append(
                    CallSite(
                        ref=ref,
                        npos=sum(not isinstance(a, ast.Starred) for a in node.args),
                        keywords=tuple(k.arg for k in node.keywords if k.arg is not None),
                        star=any(isinstance(a, ast.Starred) for a in node.args),
                        dstar=any(k.arg is None for k in node.keywords),
                        where=self.at(node),
                    )
                )

    def _record(self, ref: Ref, node: ast.AST) -> None:
        if ref.method is not None:
            self.uses.methods.setdefault((ref.path, ref.method), []).append(self.at(node))
        elif ref.path != "vllm":
            self.uses.names.setdefault(ref.path, []).append(self.at(node))


def scan_package(report: Report) -> Uses:
    uses = Uses()
    for path in sorted(PACKAGE.rglob("*.py")):
        try:
            tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
        except SyntaxError as exc:
            report.fail(f"parse {_rel(path)}", f"SyntaxError: {exc}")
            continue
        FileScan(path, tree, uses).run()
    return uses


# ------------------------------------------------------------- vLLM resolution


def resolve_path(path: str) -> Any:
    """The object at a dotted vLLM path: getattr first, else import the submodule."""
    parts = path.split(".")
    obj = importlib.import_module(parts[0])
    for i in range(1, len(parts)):
        name = parts[i]
        if hasattr(obj, name):
            obj = getattr(obj, name)
            continue
        prefix = ".".join(parts[: i + 1])
        if inspect.ismodule(obj):
            try:
                obj = importlib.import_module(prefix)
                continue
            except ModuleNotFoundError as exc:
                if exc.name != prefix:
                    raise
        raise CheckError(f"{'.'.join(parts[:i])} has no attribute {name!r}")
    return obj


def instance_class(path: str) -> type:
    """The class of what calling ``path`` returns: the class itself, or a callable's
    return annotation (``trainer_init() -> TrainerWeightTransferEngine``)."""
    obj = resolve_path(path)
    if inspect.isclass(obj):
        return obj
    ann = inspect.signature(obj).return_annotation
    if isinstance(ann, str):
        ann = eval(ann, getattr(inspect.unwrap(obj), "__globals__", {}))  # noqa: S307
    if inspect.isclass(ann):
        return ann
    raise CheckError(f"cannot tell what {path}() returns (annotation {ann!r})")


def method_label(ref: Ref) -> str:
    """``vllm.LLM.generate``; ``X.make() -> Engine.send`` when a factory made the object."""
    if ref.method is None:
        return ref.path
    try:
        cls = instance_class(ref.path)
    except Exception:  # noqa: BLE001 - the label only
        return f"{ref.path}().{ref.method}"
    if cls is resolve_path(ref.path):
        return f"{ref.path}.{ref.method}"
    return f"{ref.path}() -> {cls.__qualname__}.{ref.method}"


def _where(sites: list[str]) -> str:
    uniq = list(dict.fromkeys(sites))
    return ", ".join(uniq[:4]) + (f", +{len(uniq) - 4}" if len(uniq) > 4 else "")


def callable_signature(ref: Ref) -> tuple[inspect.Signature, bool]:
    """The signature a call site binds against, and whether ``self`` is in it."""
    if ref.method is None:
        return inspect.signature(resolve_path(ref.path)), False
    obj = instance_class(ref.path)
    if not hasattr(obj, ref.method):
        raise CheckError(f"{obj.__qualname__} has no attribute {ref.method!r}")
    raw = inspect.getattr_static(obj, ref.method)
    fn = getattr(obj, ref.method)
    if isinstance(raw, staticmethod | classmethod) or not inspect.isfunction(raw):
        return inspect.signature(fn), False
    return inspect.signature(fn), True  # plain method looked up on the class: has self


def check_call(report: Report, sites: list[CallSite]) -> None:
    site = sites[0]
    where = _where([s.where for s in sites])
    label = method_label(site.ref)
    try:
        sig, with_self = callable_signature(site.ref)
    except CheckError as exc:
        report.fail(f"{label}(...) signature", f"{exc} (called at {where})")
        return
    except Exception as exc:  # noqa: BLE001
        report.fail(f"{label}(...) signature", _describe(exc))
        return
    params = sig.parameters
    var_kw = any(p.kind is p.VAR_KEYWORD for p in params.values())
    for kw in site.keywords:
        p = params.get(kw)
        if p is not None and p.kind in (p.POSITIONAL_OR_KEYWORD, p.KEYWORD_ONLY):
            report.ok(f"{label}({kw}=)", where)
        elif var_kw:
            report.ok(f"{label}({kw}=)", f"only through **kwargs; {where}")
        else:
            report.fail(
                f"{label}({kw}=)",
                f"no such keyword parameter in {label}{sig} (called at {where})",
            )
    args = ([None] if with_self else []) + [None] * site.npos
    kwargs = dict.fromkeys(site.keywords)
    shape = ", ".join(
        [f"{site.npos} positional"] * bool(site.npos)
        + [f"{k}=" for k in site.keywords]
        + ["*args"] * site.star
        + ["**kwargs"] * site.dstar
    )
    try:
        if site.star or site.dstar:
            sig.bind_partial(*args, **kwargs)
        else:
            sig.bind(*args, **kwargs)
    except TypeError as exc:
        report.fail(f"{label}({shape}) binds", f"{exc}; the signature is {label}{sig} ({where})")
        return
    report.ok(f"{label}({shape}) binds", where)


def check_names(report: Report, uses: Uses) -> None:
    for module, sites in sorted(uses.modules.items()):
        report.check(f"import {module}", lambda m=module, s=sites: _import(m, s))
    for name, sites in sorted(uses.names.items()):
        report.check(name, lambda n=name, s=sites: (resolve_path(n), _where(s))[1])
    for (cls, method), sites in sorted(uses.methods.items()):

        def has(c: str = cls, m: str = method, s: list[str] = sites) -> str:
            owner = instance_class(c)
            if not hasattr(owner, m) and not _set_in_init(owner, m):
                raise CheckError(
                    f"{owner.__qualname__} has no attribute {m!r} (used at {_where(s)})"
                )
            return _where(s)

        report.check(method_label(Ref(cls, instance=True, method=method)), has)


def _set_in_init(owner: type, name: str) -> bool:
    """An instance attribute: ``self.NAME = ...`` in the class's ``__init__``."""
    try:
        return f"self.{name} =" in inspect.getsource(owner.__init__)
    except (OSError, TypeError):
        return False


# Attribute chains below ``self.llm.llm_engine`` (the name check sees the first link only).
ENGINE_CHAINS = [
    ("vllm.v1.engine.llm_engine.LLMEngine", "reset_encoder_cache"),
    ("vllm.v1.engine.llm_engine.LLMEngine", "engine_core"),
    ("vllm.v1.engine.core_client.EngineCoreClient", "shutdown"),
]


def check_engine_chains(report: Report) -> None:
    """``llm.llm_engine.reset_encoder_cache()`` and ``llm.llm_engine.engine_core.shutdown()``."""
    for path, name in ENGINE_CHAINS:

        def has(path: str = path, name: str = name) -> str:
            owner = resolve_path(path)
            if not hasattr(owner, name) and not _set_in_init(owner, name):
                raise CheckError(f"{path} has no attribute {name!r}")
            return "vllm_engine.py"

        report.check(f"{path}.{name}", has)


def _import(module: str, sites: list[str]) -> str:
    importlib.import_module(module)
    return _where(sites)


def check_calls(report: Report, uses: Uses) -> None:
    groups: dict[tuple, list[CallSite]] = {}
    for c in uses.calls:
        key = (c.ref.path, c.ref.instance, c.ref.method, c.npos, c.keywords, c.star, c.dstar)
        groups.setdefault(key, []).append(c)
    for key in sorted(groups, key=lambda k: (k[0], k[2] or "", k[3], k[4])):
        check_call(report, groups[key])


def check_overrides(report: Report, uses: Uses, r2dist_objects: dict[str, Any]) -> None:
    """r2dist classes deriving from vLLM classes: each overridden method keeps its parameters."""
    for cls_name, base_path, where in uses.subclasses:
        cls = r2dist_objects.get(cls_name)
        if cls is None:
            report.note(f"{cls_name} ({where}) not imported; its overrides are not checked")
            continue
        base = resolve_path(base_path)
        for name, own in vars(cls).items():
            if name.startswith("_") or not hasattr(base, name):
                continue
            what = f"{cls_name}.{name} overrides {base_path}.{name}"
            theirs = inspect.getattr_static(base, name)

            def same(own: Any = own, theirs: Any = theirs) -> str:
                if isinstance(theirs, property) or isinstance(own, property | cached_property):
                    return "property"
                if inspect.isfunction(own) and inspect.isfunction(theirs):
                    a = list(inspect.signature(own).parameters)
                    b = list(inspect.signature(theirs).parameters)
                    if a != b:
                        raise CheckError(f"parameters {a} != vLLM's {b}")
                    return f"parameters {a}"
                return type(own).__name__

            report.check(what, same)


# --------------------------------------------------------------- real objects


def r2dist_import(report: Report, module: str) -> Any | None:
    try:
        mod = importlib.import_module(module)
    except Exception as exc:  # noqa: BLE001
        report.fail(f"import {module} (r2dist, in this environment)", _describe(exc))
        return None
    report.ok(f"import {module} (r2dist, in this environment)")
    return mod


def qwen_config_dir(tmp: Path) -> Path:
    """A directory with a Qwen2.5-VL config.json (what ``max_model_len`` reads)."""
    from transformers import Qwen2_5_VLConfig

    path = tmp / "qwen2_5_vl_config"
    Qwen2_5_VLConfig().save_pretrained(str(path))
    return path


def configs(report: Report) -> Iterator[tuple[str, Any]]:
    """The recipes' configs, or plain ``Config()``s when ``r2dist.recipes`` cannot import."""
    try:
        from r2dist.recipes import load_config
    except Exception as exc:  # noqa: BLE001
        report.note(
            f"r2dist.recipes does not import here ({_describe(exc)}): llm_kwargs is checked "
            "with r2dist.config.Config() (rollout.engine=vllm, ray.colocate true and false) "
            f"instead of the recipes {', '.join(RECIPES)}"
        )
        from r2dist.config import Config

        for colocate in (True, False):
            cfg = Config()
            cfg.rollout.engine = "vllm"
            cfg.ray.colocate = colocate
            cfg.rollout.sleep_when_idle = colocate
            if colocate:
                cfg.model.dtype = "bfloat16"
            yield f"Config(colocate={colocate})", cfg
        return
    report.ok("import r2dist.recipes (r2dist, in this environment)")
    for name in RECIPES:
        try:
            cfg = load_config(name, [])
        except Exception as exc:  # noqa: BLE001
            report.fail(f"recipe {name} loads", _describe(exc))
            continue
        yield name, cfg


def _literal_choices(annotation: Any) -> tuple[Any, ...] | None:
    """The allowed values of a ``Literal[...]`` annotation (None when any value may do)."""
    if typing.get_origin(annotation) is typing.Literal:
        return typing.get_args(annotation)
    return None


def check_llm_kwargs(report: Report, vllm: Any, engine_mod: Any, extra: list[str]) -> None:
    from vllm.config.weight_transfer import WeightTransferConfig
    from vllm.distributed.weight_transfer import (
        WeightTransferEngineFactory,
        WeightTransferTrainerFactory,
    )
    from vllm.engine.arg_utils import EngineArgs

    llm_params = {
        n: p
        for n, p in inspect.signature(vllm.LLM.__init__).parameters.items()
        if n != "self" and p.kind not in (p.VAR_KEYWORD, p.VAR_POSITIONAL)
    }
    engine_params = dict(inspect.signature(EngineArgs).parameters)
    forwards = any(
        p.kind is p.VAR_KEYWORD for p in inspect.signature(vllm.LLM.__init__).parameters.values()
    )

    by_key: dict[str, list[tuple[str, Any]]] = {}
    backends: dict[str, list[str]] = {}
    with tempfile.TemporaryDirectory() as tmp:
        model_dir = qwen_config_dir(Path(tmp))
        for name, cfg in configs(report):
            try:
                kwargs = engine_mod.llm_kwargs(cfg, model_dir, enforce_eager=False)
            except Exception as exc:  # noqa: BLE001
                report.fail(f"llm_kwargs({name})", _describe(exc))
                continue
            for k in extra:
                kwargs[k] = None  # --extra-llm-kwarg: a keyword vLLM does not take
            for k, v in kwargs.items():
                by_key.setdefault(k, []).append((name, v))

            def engine_args(kwargs: dict[str, Any] = kwargs) -> str:
                ea = EngineArgs(**kwargs)
                return f"max_model_len={ea.max_model_len}"

            report.check(f"EngineArgs(**llm_kwargs({name})) constructs", engine_args)
            wt = kwargs.get("weight_transfer_config")
            if isinstance(wt, dict):

                def wt_config(wt: dict[str, Any] = wt) -> str:
                    return f"backend={WeightTransferConfig(**wt).backend!r}"

                if report.check(f"WeightTransferConfig(**{wt!r}) [{name}]", wt_config):
                    backends.setdefault(WeightTransferConfig(**wt).backend, []).append(name)
            else:
                report.fail(
                    f"llm_kwargs({name})['weight_transfer_config']",
                    f"expected a dict for WeightTransferConfig(**...), got {wt!r}",
                )

    for key, values in by_key.items():
        where = ", ".join(dict.fromkeys(n for n, _ in values))
        what = f"vllm.LLM({key}=)"
        if key in llm_params:
            param, owner = llm_params[key], "LLM.__init__"
        elif key in engine_params and forwards:
            param, owner = engine_params[key], "EngineArgs, through LLM(**kwargs)"
        else:
            report.fail(
                what,
                f"neither a parameter of vllm.LLM.__init__ nor a field of "
                f"vllm.engine.arg_utils.EngineArgs (from llm_kwargs; {where})",
            )
            continue
        choices = _literal_choices(param.annotation)
        bad = [v for _, v in values if choices is not None and v not in choices]
        if bad:
            report.fail(what, f"value(s) {bad!r} not in {owner}'s Literal{list(choices)}")
        else:
            report.ok(what, f"{owner}; {where}")

    for backend, names in sorted(backends.items()):
        if backend.startswith("r2dist_"):
            report.check(
                f"r2dist's engine {backend!r} registers with WeightTransferEngineFactory",
                lambda b=backend: _registers(b, WeightTransferEngineFactory),
            )
            continue  # r2dist's own senders drive it (r2dist.sync.senders)
        for factory in (WeightTransferEngineFactory, WeightTransferTrainerFactory):
            what = f"weight transfer backend {backend!r} in {factory.__name__}._registry"
            if backend in factory._registry:
                report.ok(what, ", ".join(names))
            else:
                report.fail(what, f"registered: {sorted(factory._registry)}")


def _registers(backend: str, factory: Any) -> str:
    """The plugin's ``register()`` (vLLM calls it in every process) adds ``backend``, and
    its class loads against this vLLM."""
    from r2dist.sync.vllm_plugin import register

    register()
    if backend not in factory._registry:
        raise CheckError(f"registered: {sorted(factory._registry)}")
    return factory._registry[backend]().__qualname__


class ProcessorStub:
    """Stands in for r2dist's VisionTextProcessor: the two attributes sampling_kwargs reads."""

    eos_token_id = 151645
    banned_token_ids = [151652, 151653, 151655, 151656]


def check_sampling_kwargs(report: Report, vllm: Any) -> None:
    inputs = r2dist_import(report, "r2dist.rollout.vllm_inputs")
    base = r2dist_import(report, "r2dist.rollout.base")
    if inputs is None or base is None:
        return
    sp = vllm.SamplingParams
    fields = set(getattr(sp, "__struct_fields__", ()) or inspect.signature(sp).parameters)
    variants = {
        "sampled": base.SamplingParams(temperature=1.0, top_p=0.95, max_new_tokens=4096, seed=3),
        "greedy": base.SamplingParams(max_new_tokens=4096, greedy=True),
    }
    # n as r2dist asks: a GRPO group of 6 sampled, 1 greedy answer per eval prompt
    # (vLLM refuses greedy sampling with n > 1).
    group = {"sampled": 6, "greedy": 1}
    by_key: dict[str, list[str]] = {}
    for name, params in variants.items():
        try:
            kwargs = inputs.sampling_kwargs(params, group[name], 12, ProcessorStub())
        except Exception as exc:  # noqa: BLE001
            report.fail(f"sampling_kwargs({name}, ProcessorStub)", _describe(exc))
            continue
        for k in kwargs:
            by_key.setdefault(k, []).append(name)

        def construct(kwargs: dict[str, Any] = kwargs) -> str:
            sp(**kwargs)
            return f"{sorted(kwargs)}; ProcessorStub for the processor"

        report.check(f"vllm.SamplingParams(**sampling_kwargs({name})) constructs", construct)
    for key, names in by_key.items():
        if key in fields and not key.startswith("_"):
            report.ok(f"vllm.SamplingParams({key}=)", f"sampling_kwargs: {', '.join(names)}")
        else:
            report.fail(
                f"vllm.SamplingParams({key}=)",
                f"not a field of vllm.SamplingParams (public fields: "
                f"{sorted(f for f in fields if not f.startswith('_'))})",
            )


def check_senders(report: Report) -> dict[str, Any]:
    """trainer_init_info, trainer_init's keywords, the client protocol, Zero3Source."""
    found: dict[str, Any] = {}
    import torch
    from vllm.distributed.weight_transfer import (
        ParamMeta,
        VLLMWeightSyncClient,
        WeightSource,
        WeightTransferTrainerFactory,
    )
    from vllm.distributed.weight_transfer.ipc_engine import IPCTrainerInitInfo
    from vllm.distributed.weight_transfer.nccl_engine import NCCLTrainerInitInfo

    def trainer_init_keywords() -> str:
        params = inspect.signature(WeightTransferTrainerFactory.trainer_init).parameters
        missing = [k for k in ("client", "source") if k not in params]
        if missing:
            raise CheckError(
                f"no keyword(s) {missing} in trainer_init{inspect.signature(WeightTransferTrainerFactory.trainer_init)}"
            )
        return "client=, source="

    report.check(
        "WeightTransferTrainerFactory.trainer_init(init_info, client=, source=)",
        trainer_init_keywords,
    )

    senders = r2dist_import(report, "r2dist.sync.senders")
    vllm_senders = r2dist_import(report, "r2dist.sync.vllm_senders")
    client_mod = r2dist_import(report, "r2dist.sync.client")
    source_mod = r2dist_import(report, "r2dist.sync.source")

    if senders is not None and vllm_senders is not None:
        found.update(vars(vllm_senders))
        expected = {"ipc": (IPCTrainerInitInfo, 0), "nccl": (NCCLTrainerInitInfo, 1)}
        for backend, (cls, rank) in expected.items():

            def build(backend: str = backend, cls: type = cls, rank: int = rank) -> str:
                spec = senders.SenderSpec(
                    backend=backend,
                    rank=rank,
                    world_size=2,
                    device_keys=(0, 1),
                    num_engines=2,
                    ranks_per_engine=1,
                    bucket_mb=1,
                    timeout_s=60.0,
                )
                source = source_mod.ModelWeights(torch.nn.Linear(8, 8), 1)
                info = vllm_senders.trainer_init_info(spec, source)
                if type(info) is not cls:
                    raise CheckError(f"built {type(info).__name__}, expected {cls.__name__}")
                if info.backend != backend:
                    raise CheckError(f"its backend is {info.backend!r}, expected {backend!r}")
                if backend not in WeightTransferTrainerFactory._registry:
                    raise CheckError(
                        f"{backend!r} not in WeightTransferTrainerFactory._registry "
                        f"{sorted(WeightTransferTrainerFactory._registry)}"
                    )
                shown = {f.name: getattr(info, f.name) for f in dataclasses.fields(info)}
                return f"{cls.__name__}({', '.join(f'{k}={v!r}' for k, v in shown.items())})"

            note = " (rank 1: rank 0 asks ray for an endpoint)" if backend == "nccl" else ""
            report.check(
                f"trainer_init_info(SenderSpec(backend={backend!r}, rank={rank})){note}", build
            )

    if client_mod is not None:
        client_cls = client_mod.RolloutClient

        def structural() -> str:
            if not isinstance(client_cls([]), VLLMWeightSyncClient):
                raise CheckError("RolloutClient does not satisfy the runtime_checkable protocol")
            return "runtime_checkable protocol"

        report.check("isinstance(RolloutClient([]), VLLMWeightSyncClient)", structural)
        protocol_methods = [
            n
            for n, v in vars(VLLMWeightSyncClient).items()
            if inspect.isfunction(v) and not n.startswith("_")
        ]
        for method in protocol_methods:

            def same(method: str = method) -> str:
                want = inspect.signature(getattr(VLLMWeightSyncClient, method)).parameters
                if not hasattr(client_cls, method):
                    raise CheckError("RolloutClient lacks it")
                have = inspect.signature(getattr(client_cls, method)).parameters
                if list(want) != list(have):
                    raise CheckError(f"parameters {list(have)} != the protocol's {list(want)}")
                for n, p in want.items():
                    q = have[n]
                    if p.kind is not q.kind:
                        raise CheckError(
                            f"{n} is {q.kind.description}, the protocol's {p.kind.description}"
                        )
                    if p.default is not p.empty and q.default is q.empty:
                        raise CheckError(f"{n} has no default; the protocol's is {p.default!r}")
                return f"({', '.join(list(want)[1:])})"

            report.check(f"RolloutClient.{method} matches VLLMWeightSyncClient.{method}", same)

    if vllm_senders is not None and source_mod is not None:
        model = torch.nn.Linear(4, 3)
        want = [(n, tuple(p.shape), p.dtype) for n, p in model.named_parameters()]

        def zero3() -> str:
            src = vllm_senders.Zero3Source(source_mod.ModelWeights(model, bucket_mb=1))
            if not isinstance(src, WeightSource):
                raise CheckError("not a vLLM WeightSource")
            meta = src.metadata
            if not all(type(m) is ParamMeta for m in meta):
                raise CheckError(
                    f"metadata holds {sorted({type(m).__name__ for m in meta})}, not ParamMeta"
                )
            got = [(m.name, tuple(m.shape), m.dtype) for m in meta]
            if got != want:
                raise CheckError(f"metadata {got} != the model's {want}")
            if not src.implements_iter_full():
                raise CheckError("implements_iter_full() is False")
            if src.implements_iter_local():
                raise CheckError("implements_iter_local() is True (r2dist has no iter_local)")
            full = [(n, tuple(t.shape), t.dtype) for n, t in src.iter_full()]
            if full != want:
                raise CheckError(f"iter_full gives {full}, expected {want}")
            if src.owned_names(0) != [n for n, _, _ in want]:
                raise CheckError(f"owned_names(0) = {src.owned_names(0)}")
            return "metadata: ParamMeta; implements_iter_full(); iter_full names/shapes/dtypes"

        report.check(
            "Zero3Source(ModelWeights(nn.Linear(4, 3), bucket_mb=1)) is a WeightSource", zero3
        )
    return found


# ----------------------------------------------------------------------- main


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument(
        "--extra-llm-kwarg",
        action="append",
        default=[],
        metavar="NAME",
        help="add NAME=None to llm_kwargs' result before it is checked (shows the check fails)",
    )
    args = ap.parse_args(argv)
    report = Report()
    version = None
    try:
        import vllm

        version = vllm.__version__
        report.ok("import vllm", f"vllm {version} from {Path(vllm.__file__).parent}")
    except Exception as exc:  # noqa: BLE001
        report.fail("import vllm", _describe(exc))
        vllm = None

    if vllm is not None:
        uses = scan_package(report)
        found: dict[str, Any] = {}
        sections: list[tuple[str, Callable[[], Any]]] = [
            ("names", lambda: check_names(report, uses)),
            ("calls", lambda: check_calls(report, uses)),
            ("engine chains", lambda: check_engine_chains(report)),
        ]
        for title, fn in sections:
            _section(report, title, fn)
        engine_mod = r2dist_import(report, "r2dist.rollout.vllm_engine")
        if engine_mod is not None:
            _section(
                report,
                "llm_kwargs",
                lambda: check_llm_kwargs(report, vllm, engine_mod, args.extra_llm_kwarg),
            )
        _section(report, "sampling_kwargs", lambda: check_sampling_kwargs(report, vllm))
        _section(report, "senders", lambda: found.update(check_senders(report) or {}))
        _section(report, "overrides", lambda: check_overrides(report, uses, found))
        if not uses.modules:
            report.fail("ast scan", f"found no vLLM import under {_rel(PACKAGE)}")

    summary = {
        "vllm_version": version,
        "checked": report.checked,
        "failed": len(report.failures),
        "failures": report.failures,
        "wall_s": round(time.monotonic() - T0, 1),
    }
    print(json.dumps(summary), flush=True)
    return 0 if not report.failures else 1


def _section(report: Report, title: str, fn: Callable[[], Any]) -> None:
    """Run one group of checks; an error in the checker itself is a failure too."""
    try:
        fn()
    except Exception as exc:  # noqa: BLE001
        report.fail(f"check section {title!r}", _describe(exc))


if __name__ == "__main__":
    sys.exit(main())
