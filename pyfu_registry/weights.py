"""Load weights into a module from a LOCAL file: a pyfu state dict / checkpoint, or a
torchvision classification model's state dict mapped onto a backbone's encoder.

Nothing is downloaded: a path with ``://`` is refused, files are read with
``torch.load(path, map_location="cpu", weights_only=True)``.

Accepted file contents: a plain state dict; a dict whose ``model`` or ``state_dict`` entry is
one (a pyfu checkpoint is the former). A leading ``module.`` (DDP) or ``_orig_mod.``
(``torch.compile``) on every key is removed. ``prefix`` then selects the keys starting with it
and strips it (``prefix="lidar_backbone."`` takes the lidar backbone out of a whole-model
checkpoint).

Sources:

* ``pyfu``: keys are the module's own ``state_dict`` keys.
* ``torchvision``: keys of a torchvision model (``efficientnet_b1().state_dict()``,
  ``resnet101().state_dict()``, ...). The module must hold exactly one torchvision encoder (a
  submodule with ``weights_source == "torchvision"``, as the paper backbones' ``encoder``):
  torchvision key ``K`` maps to ``<encoder path>.model.K`` (e.g. ``features.3.0.block.1.0.weight``
  -> ``encoder.model.features.3.0.block.1.0.weight``). Keys of parts the encoder removed
  (``classifier``, ``fc``, stages after the last tap) are reported as ``dropped``. The stem
  convolution (``stem_key``) may have other input channels than the file's 3: the first
  ``min`` channels are copied, every extra channel is set to the mean over the file's channels
  (the 5-channel range-image stem: RGB weights on range, x, y and the mean on z, remission),
  noted in the report.
* ``auto``: whichever of the two matches more keys; when neither matches any and no ``prefix``
  is given, the file's top-level key prefixes are tried (``lidar_backbone.`` of a stage
  checkpoint given as a backbone's checkpoint) and the best is noted in the report.

Shape mismatches are reported, never loaded and never crash; ``strict=True`` raises
:class:`PluginError` (before touching the module) when anything is missing, unexpected or
mismatched.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import torch
from torch import nn

from .errors import DataError, PluginError

Source = Literal["auto", "pyfu", "torchvision"]
_WRAPPER_PREFIXES = ("module.", "_orig_mod.")


@dataclass
class LoadReport:
    """What a load did: keys loaded, left untouched, ignored, or refused for their shape.

    ``missing``: keys of the target (the whole module for ``pyfu``, the encoder for
    ``torchvision``) that got no value. ``uncovered``: module keys outside the encoder, which a
    torchvision file cannot cover (decoder, classifier). ``unexpected``: file keys with no place
    in the module; ``dropped``: torchvision keys of parts the encoder removed by design.
    ``mismatched``: ``(key, file shape, module shape)``. ``notes``: adaptations made.
    """

    source: str
    loaded: list[str] = field(default_factory=list)
    missing: list[str] = field(default_factory=list)
    unexpected: list[str] = field(default_factory=list)
    mismatched: list[tuple[str, tuple[int, ...], tuple[int, ...]]] = field(default_factory=list)
    dropped: list[str] = field(default_factory=list)
    uncovered: list[str] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)

    @property
    def complete(self) -> bool:
        """True when nothing is missing, unexpected or mismatched."""
        return not (self.missing or self.unexpected or self.mismatched)

    def __str__(self) -> str:
        lines = [
            f"source {self.source}: loaded {len(self.loaded)}, missing {len(self.missing)}, "
            f"unexpected {len(self.unexpected)}, shape mismatch {len(self.mismatched)}, "
            f"dropped {len(self.dropped)}, not covered {len(self.uncovered)}"
        ]
        lines += [f"  note: {n}" for n in self.notes]
        for name, keys in (("missing", self.missing), ("unexpected", self.unexpected)):
            if keys:
                lines.append(f"  {name}: {_names(keys)}")
        if self.mismatched:
            lines.append("  shape mismatch: " + _names(f"{k} {a} vs {b}" for k, a, b in self.mismatched))
        return "\n".join(lines)


def _names(keys, limit: int = 6) -> str:
    keys = list(keys)
    more = f" ... (+{len(keys) - limit} more)" if len(keys) > limit else ""
    return ", ".join(keys[:limit]) + more


def read_state_dict(path: str | Path, prefix: str | None = None) -> dict[str, torch.Tensor]:
    """The tensors of a local weights file (unwrapped, wrapper prefixes and ``prefix`` stripped)."""
    text = str(path)
    if "://" in text:
        raise PluginError(f"weights must be a local file path, not a URL: {text!r} (nothing is downloaded)")
    file = Path(text).expanduser()
    if not file.is_file():
        raise DataError(f"weights file {file} does not exist")
    try:
        payload = torch.load(file, map_location="cpu", weights_only=True)
    except Exception as error:  # unreadable, truncated, or holding pickled objects
        raise DataError(f"weights file {file} cannot be read safely: {error}") from error
    state = payload
    if isinstance(payload, dict):
        for key in ("model", "state_dict"):
            if isinstance(payload.get(key), dict):
                state = payload[key]
                break
    if not isinstance(state, dict) or not state or not all(isinstance(v, torch.Tensor) for v in state.values()):
        raise DataError(f"weights file {file} holds no state dict (a mapping of names to tensors)")
    state = dict(state)
    for wrapper in _WRAPPER_PREFIXES:
        if all(k.startswith(wrapper) for k in state):
            state = {k[len(wrapper):]: v for k, v in state.items()}
    if prefix:
        selected = {k[len(prefix):]: v for k, v in state.items() if k.startswith(prefix)}
        if not selected:
            raise DataError(f"weights file {file} has no key starting with {prefix!r}")
        state = selected
    return state


def _torchvision_encoders(module: nn.Module) -> list[tuple[str, nn.Module]]:
    return [(n, m) for n, m in module.named_modules() if getattr(m, "weights_source", None) == "torchvision"]


def _resolves(root: nn.Module, key: str) -> bool:
    """True when the module path of ``key`` (all but the last name) exists under ``root``."""
    path = key.rpartition(".")[0]
    try:
        root.get_submodule(path)
    except AttributeError:
        return False
    return True


def _adapt_stem(value: torch.Tensor, shape: tuple[int, ...]) -> torch.Tensor | None:
    """A 4-D conv weight brought to ``shape``'s input channels (copy, extra channels = mean), or None."""
    if value.dim() != 4 or len(shape) != 4 or tuple(value.shape[:1] + value.shape[2:]) != (shape[0], *shape[2:]):
        return None
    have, want = value.shape[1], shape[1]
    if want <= have:
        return value[:, :want].clone()
    extra = value.mean(dim=1, keepdim=True).expand(-1, want - have, -1, -1)
    return torch.cat([value, extra], dim=1)


def _plan(module: nn.Module, state: dict[str, torch.Tensor], source: str) -> tuple[dict[str, torch.Tensor], LoadReport]:
    """What to load (module keys -> tensors) and the report, for one explicit source."""
    own = module.state_dict()
    report = LoadReport(source)
    mapped: dict[str, tuple[str, torch.Tensor]] = {}
    stem = None
    if source == "torchvision":
        encoders = _torchvision_encoders(module)
        if len(encoders) != 1:
            raise PluginError(
                f"torchvision weights need exactly one torchvision encoder in the module, found {len(encoders)}; "
                "pass the backbone itself (e.g. model.camera_backbone)")
        path, encoder = encoders[0]
        base = f"{path}.model." if path else "model."
        stem = base + encoder.stem_key
        for key, value in state.items():
            if _resolves(encoder.model, key):
                mapped[base + key] = (key, value)
            else:
                report.dropped.append(key)
        scope = [k for k in own if k.startswith(base)]
        report.uncovered = [k for k in own if not k.startswith(base)]
    else:
        mapped = {k: (k, v) for k, v in state.items()}
        scope = list(own)
    loadable: dict[str, torch.Tensor] = {}
    for target, (key, value) in mapped.items():
        if target not in own:
            report.unexpected.append(key)
            continue
        want = tuple(own[target].shape)
        if tuple(value.shape) == want:
            loadable[target] = value
            continue
        adapted = _adapt_stem(value, want) if target == stem else None
        if adapted is None:
            report.mismatched.append((key, tuple(value.shape), want))
            continue
        loadable[target] = adapted
        report.notes.append(
            f"{target}: stem adapted from {value.shape[1]} to {want[1]} input channels "
            + ("(first channels copied, extra channels = mean over the file's channels)" if want[1] > value.shape[1]
               else "(first channels kept)"))
    report.loaded = sorted(loadable)
    report.missing = [k for k in scope if k not in loadable]
    return loadable, report


def _plan_under_prefix(
    module: nn.Module, state: dict[str, torch.Tensor], loadable: dict[str, torch.Tensor], report: LoadReport,
) -> tuple[dict[str, torch.Tensor], LoadReport]:
    """``auto`` on a file where nothing fits: try each top-level prefix of its keys (a whole-model
    or stage checkpoint given for one backbone, e.g. ``lidar_backbone.``) and keep the best."""
    for top in sorted({k.split(".", 1)[0] for k in state if "." in k}):
        head = f"{top}."
        candidate, candidate_report = _plan(module, {k[len(head):]: v for k, v in state.items() if k.startswith(head)},
                                            "pyfu")
        if len(candidate) > len(loadable):
            loadable, report = candidate, candidate_report
            report.notes.append(f"keys taken from under the prefix {head!r} of the file (pass prefix= to choose)")
    return loadable, report


def load_weights(
    module: nn.Module, path: str | Path, *, prefix: str | None = None, strict: bool = False, source: Source = "auto",
) -> LoadReport:
    """Load a local weights file into ``module`` (see the module docstring); returns the report."""
    if source not in ("auto", "pyfu", "torchvision"):
        raise PluginError(f"unknown weights source {source!r}; expected auto, pyfu or torchvision")
    state = read_state_dict(path, prefix)
    if source == "auto":
        loadable, report = _plan(module, state, "pyfu")
        if len(_torchvision_encoders(module)) == 1:
            tv_loadable, tv_report = _plan(module, state, "torchvision")
            if len(tv_loadable) > len(loadable):
                loadable, report = tv_loadable, tv_report
        if prefix is None and not loadable:
            loadable, report = _plan_under_prefix(module, state, loadable, report)
    else:
        loadable, report = _plan(module, state, source)
    if strict and not report.complete:
        raise PluginError(f"weights {path} do not fit {type(module).__name__} strictly:\n{report}")
    if loadable:
        result = module.load_state_dict(loadable, strict=False)
        assert not result.unexpected_keys, result.unexpected_keys
    return report


__all__ = ["LoadReport", "load_weights", "read_state_dict"]
