"""Checkpoint files against our modules: read, apply the official loader's own edits, compare keys.

Each paper model registers a `CheckpointSpec`: how to build the module (on the meta device, so a
692M-parameter ViT costs no memory), what TRAM's loader does to the file before loading (prefix
stripping, row trimming, ignored prefixes), and whether that load is strict. `check_checkpoint`
answers "would this file load exactly as the official code loads it?" with every missing,
unexpected and mis-shaped key by name.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path

import torch


class CheckpointError(ValueError):
    """A checkpoint that cannot be read or does not match the module; the message names the file."""


@dataclass(frozen=True)
class CheckpointSpec:
    name: str
    build: Callable[[], torch.nn.Module]             # the full-size module, any device
    prepare: Callable[[object], dict]                 # file object -> state_dict as the official loader edits it
    ignored_prefixes: tuple[str, ...] = ()           # keys the official loader tolerates either way
    description: str = ""
    read: Callable[[Path], object] | None = None      # file -> object, where not a torch file (detectron2's pickle)


@dataclass
class KeyReport:
    missing: list[str] = field(default_factory=list)
    unexpected: list[str] = field(default_factory=list)
    mismatched: list[tuple[str, tuple, tuple]] = field(default_factory=list)  # name, file shape, module shape
    ignored: list[str] = field(default_factory=list)
    matched: int = 0

    @property
    def ok(self) -> bool:
        return not (self.missing or self.unexpected or self.mismatched)

    def format(self, limit: int = 50) -> str:
        lines = [f"matched {self.matched} keys; {len(self.ignored)} ignored as the official loader does"]
        for title, items in (("missing", self.missing), ("unexpected", self.unexpected)):
            lines.append(f"{title}: {len(items)}")
            lines += [f"  {name}" for name in items[:limit]]
            if len(items) > limit:
                lines.append(f"  ... and {len(items) - limit} more")
        lines.append(f"mis-shaped: {len(self.mismatched)}")
        lines += [f"  {name}: file {list(a)} vs module {list(b)}" for name, a, b in self.mismatched[:limit]]
        return "\n".join(lines)


_SPECS: dict[str, Callable[[], CheckpointSpec]] = {}


def register_checkpoint(name: str):
    """Decorator for a zero-argument function returning the model's CheckpointSpec (imported lazily)."""
    def wrap(factory):
        _SPECS[name] = factory
        return factory
    return wrap


def checkpoint_spec(name: str) -> CheckpointSpec:
    _import_model_modules()
    if name not in _SPECS:
        raise CheckpointError(f"unknown model {name!r}; known: {', '.join(sorted(_SPECS))}")
    return _SPECS[name]()


def known_models() -> list[str]:
    _import_model_modules()
    return sorted(_SPECS)


def _import_model_modules() -> None:
    # Each paper backend registers itself on import; importing them here keeps the CLI one call.
    import importlib

    for module in ("tram_engine.body.vimo", "tram_engine.camera.droid", "tram_engine.depth.zoedepth",
                   "tram_engine.depth.depth_anything", "tram_engine.people.paper.vitdet",
                   "tram_engine.people.paper.sam", "tram_engine.people.paper.deva"):
        try:
            importlib.import_module(module)
        except ModuleNotFoundError as exc:
            if exc.name is None or not module.startswith(exc.name):
                raise


def read_checkpoint(path: str | Path) -> object:
    """torch.load with weights_only (no code runs from the file) and errors that name the file."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"{path}: no such checkpoint file")
    try:
        # Training checkpoints also pickle numpy arrays and scalars (data permutations, metrics):
        # allow exactly those, still without running any code from the file.
        with torch.serialization.safe_globals(_numpy_globals()):
            return torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # torch raises many types for truncated or foreign files
        first = str(exc).strip().splitlines()[-1][:300] if str(exc).strip() else type(exc).__name__
        raise CheckpointError(f"{path}: not a readable PyTorch checkpoint ({type(exc).__name__}: {first})") from exc


def _numpy_globals() -> list:
    import numpy as np

    dtypes = [type(np.dtype(code)) for code in ("b1", "i1", "i2", "i4", "i8", "u1", "u2", "u4", "u8", "f2", "f4", "f8")]
    return [np.core.multiarray._reconstruct, np.core.multiarray.scalar, np.ndarray, np.dtype, *dtypes]


def module_shapes(module: torch.nn.Module) -> dict[str, tuple]:
    return {name: tuple(t.shape) for name, t in module.state_dict().items()}


def compare_keys(expected: Mapping[str, tuple], found: Mapping[str, object],
                 ignored_prefixes: tuple[str, ...] = ()) -> KeyReport:
    report = KeyReport()
    for name, tensor in found.items():
        if name.startswith(ignored_prefixes) and name not in expected:
            report.ignored.append(name)
            continue
        if name not in expected:
            report.unexpected.append(name)
            continue
        shape = tuple(getattr(tensor, "shape", ()))
        if shape != tuple(expected[name]):
            report.mismatched.append((name, shape, tuple(expected[name])))
        else:
            report.matched += 1
    report.missing = [n for n in expected if n not in found and not n.startswith(ignored_prefixes)]
    return report


def build_on_meta(build: Callable[[], torch.nn.Module]) -> torch.nn.Module:
    with torch.device("meta"):
        return build()


def check_state_dict(spec: CheckpointSpec, obj: object) -> KeyReport:
    state = spec.prepare(obj)
    return compare_keys(module_shapes(build_on_meta(spec.build)), state, spec.ignored_prefixes)


def check_checkpoint(path: str | Path, model: str) -> KeyReport:
    spec = checkpoint_spec(model)
    return check_state_dict(spec, (spec.read or read_checkpoint)(Path(path)))


def load_into(module: torch.nn.Module, spec: CheckpointSpec, obj: object, source: str = "checkpoint",
              assign: bool = False) -> KeyReport:
    """Load as the official loader would, but refuse (naming every key) where it would not match exactly.

    With `assign` the file's tensors become the parameters (for a module built on the meta device,
    so a large model is never allocated twice).
    """
    state = spec.prepare(obj)
    report = compare_keys(module_shapes(module), state, spec.ignored_prefixes)
    if not report.ok:
        raise CheckpointError(f"{source}: does not match the {spec.name} modules\n{report.format()}")
    module.load_state_dict({k: v for k, v in state.items() if k not in report.ignored}, strict=True, assign=assign)
    return report


def load_module(build: Callable[[], torch.nn.Module], spec: CheckpointSpec, obj: object, source: str,
                device: str | torch.device = "cpu") -> torch.nn.Module:
    """Build on the meta device and take the file's tensors as parameters: no random init and no
    second copy of a large model. Every persistent tensor must come from the file (checked)."""
    with torch.device("meta"):
        module = build()
    load_into(module, spec, obj, source=source, assign=True)
    return module.to(device).eval()


def state_dict_entry(obj: object, entry: str | None, source: str = "checkpoint") -> dict:
    """The state_dict inside a checkpoint object: obj[entry] where the official loader reads one."""
    if entry is not None:
        if not isinstance(obj, Mapping) or entry not in obj:
            keys = list(obj)[:8] if isinstance(obj, Mapping) else type(obj).__name__
            raise CheckpointError(f"{source}: expected a dict with a {entry!r} entry, found {keys}")
        obj = obj[entry]
    if not isinstance(obj, Mapping) or not all(isinstance(k, str) for k in obj):
        raise CheckpointError(f"{source}: expected a state_dict (names -> tensors), found {type(obj).__name__}")
    return dict(obj)
