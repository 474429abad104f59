"""Shared code of the timm backbones (``timm_camera``, ``timm_rv``): any timm model that supports
``features_only`` as the encoder, a light two-way FPN and the EfficientPS semantic head of
:mod:`pyfu_registry.layers` as the decoder.

timm is imported on first use (building a spec or a module), never when the plugins are listed.
``pretrained`` is always off: weights come only from a local file (``weights``).

Two adaptations, applied on the meta device for the static side and on the CPU for the module:

* **ceil rule**: every strided convolution or max pool must map ``n`` pixels to ``ceil(n / s)``
  (what the specs promise; the conformance kit probes odd sizes). Layers whose padding floors
  instead -- ConvNeXt's patchify stem (4x4, stride 4) and 2x2 downsamplers -- get TF-"same"
  padding (timm's ``pad_same``): zeros for convolutions, ``-inf`` for max pools.
* **horizontal-only downsampling** (lidar): see :func:`make_horizontal_only`.

The static spec comes from timm's ``feature_info`` (channels, reduction) of the model built on
the meta device, checked by a meta-device probe forward at two odd sizes (no weights are
allocated), cached per model and parameters in memory and on disk (``$PYFU_CACHE_DIR``), so that
validating a recipe again in a new process does not import timm.
"""

from __future__ import annotations

import difflib
import math
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import Any

import torch
import torch.nn.functional as F
from pydantic import Field, field_validator
from torch import nn

from pyfu_registry.errors import PluginError, SpecError
from pyfu_registry.interfaces import BackboneFeatures, PluginParams
from pyfu_registry.layers import NormName, SemanticHead, TwoWayFPN
from pyfu_registry.spec_cache import SpecCache, source_digest
from pyfu_registry.specs import BackboneInput, BackboneSpec, FeatureSpec, Stride, output_size

#: Reductions of the default taps (DESIGN §5: the camera taps at strides 4, 8, 16).
DEFAULT_TAP_REDUCTIONS = (4, 8, 16)
#: Odd input sizes of the meta-device probe that checks the stride rule and the ceil rule.
PROBE_SIZES = ((37, 75), (18, 46))


class TimmParams(PluginParams):
    """A timm encoder by name, its taps and input channels, the decoder widths, local weights."""

    model: str = Field(min_length=1, description="timm model name (one that supports features_only)")
    out_indices: tuple[int, ...] | None = Field(
        None, description="feature_info indices to tap, fine to coarse (default: the taps at reductions 4, 8, 16)")
    in_chans: int = Field(3, ge=1, description="input channels of the encoder's stem")
    fpn_channels: int = Field(64, ge=1, description="two-way FPN channels")
    head_channels: int = Field(32, ge=1, description="channels of each LSFE/DPC branch (final = taps x this)")
    dpc_levels: int = Field(1, ge=0, description="coarsest levels with a DPC instead of an LSFE")
    norm: NormName = Field("batch", description="normalisation of the decoder")
    weights: str | None = Field(None, description="local timm state-dict file (.pth/.pt/.bin/.safetensors); "
                                                  "never downloaded")

    @field_validator("out_indices")
    @classmethod
    def _increasing(cls, indices: tuple[int, ...] | None) -> tuple[int, ...] | None:
        if indices is not None and (not indices or min(indices) < 0 or sorted(set(indices)) != list(indices)):
            raise ValueError(f"out_indices {list(indices)} must be increasing non-negative feature_info indices")
        return indices

    @field_validator("weights")
    @classmethod
    def _local(cls, weights: str | None) -> str | None:
        if weights is not None and "://" in weights:
            raise ValueError(f"weights must be a local file path, not a URL: {weights!r} (nothing is downloaded)")
        return weights


@dataclass(frozen=True)
class TimmFeatures:
    """What the adapted encoder emits: the tapped feature_info indices, channels and strides."""

    indices: tuple[int, ...]
    channels: tuple[int, ...]
    strides: tuple[Stride, ...]


# --------------------------------------------------------------------------- timm, lazily


def _timm() -> Any:
    try:
        import timm
    except ImportError as error:  # a dependency of the project; missing only in a broken install
        raise PluginError(f"the timm backbones need timm ({error}); pip install timm") from None
    return timm


def _create(model: str, in_chans: int, out_indices: tuple[int, ...] | None) -> nn.Module:
    """``timm.create_model(model, features_only=True, pretrained=False)``; errors name the model."""
    timm = _timm()
    if not timm.is_model(model):
        close = difflib.get_close_matches(model, timm.list_models(), n=5, cutoff=0.75)
        hint = f"; similar names: {', '.join(close)}" if close else "; see timm.list_models()"
        raise SpecError(f"timm {timm.__version__} has no model {model!r}{hint}")
    kwargs: dict[str, Any] = {"pretrained": False, "features_only": True, "in_chans": in_chans}
    if out_indices is not None:
        kwargs["out_indices"] = out_indices
    try:
        return timm.create_model(model, **kwargs)
    except Exception as error:  # noqa: BLE001 - timm raises many kinds for models without features_only
        raise SpecError(f"timm model {model!r} cannot be built with features_only=True: "
                        f"{type(error).__name__}: {error}") from None


@lru_cache(maxsize=64)
def feature_table(model: str, in_chans: int) -> tuple[tuple[int, int], ...]:
    """``(channels, reduction)`` of every feature_info entry of ``model`` (meta device, cached)."""
    with torch.device("meta"):
        net = _create(model, in_chans, None)
    return tuple((int(i["num_chs"]), int(i["reduction"])) for i in net.feature_info.info)


def default_indices(model: str, table: tuple[tuple[int, int], ...]) -> tuple[int, ...]:
    """The first feature_info entries at reductions 4, 8 and 16."""
    reductions = [r for _, r in table]
    missing = [r for r in DEFAULT_TAP_REDUCTIONS if r not in reductions]
    if missing:
        raise SpecError(f"timm model {model!r} has no feature at reduction(s) {missing} (its feature_info "
                        f"reductions are {reductions}); choose taps with out_indices")
    return tuple(reductions.index(r) for r in DEFAULT_TAP_REDUCTIONS)


# --------------------------------------------------------------------------- the adaptations


def _axis(value: Any, axis: int) -> int:
    return int(value[axis]) if isinstance(value, (tuple, list)) else int(value)


def _downsamplers(net: nn.Module) -> list[tuple[str, nn.Module]]:
    """Strided 2-D convolutions and pools, in registration (forward) order."""
    kinds = (nn.Conv2d, nn.MaxPool2d, nn.AvgPool2d)
    return [(n, m) for n, m in net.named_modules()
            if isinstance(m, kinds) and max(_axis(m.stride, 0), _axis(m.stride, 1)) > 1]


def _pads_dynamically(layer: nn.Module) -> bool:
    """timm's ``*Same`` layers pad in forward (TF "same"): they keep the ceil rule at any stride."""
    return type(layer).__name__.endswith("Same") or isinstance(layer, SamePadded)


def keeps_ceil_rule(layer: nn.Module) -> bool:
    """True when ``layer`` maps ``n`` to ``ceil(n / stride)`` on both axes (from its geometry:
    ``2p == d(k - 1)``, or ``2p == d(k - 1) + 1 - s`` for a ceil-mode pool)."""
    if _pads_dynamically(layer):
        return True
    if isinstance(layer.padding, str):
        return False  # "same" is refused by torch for strided convolutions; "valid" floors
    dilation = getattr(layer, "dilation", 1)
    ceil_mode = bool(getattr(layer, "ceil_mode", False))
    for axis in (0, 1):
        k, s = _axis(layer.kernel_size, axis), _axis(layer.stride, axis)
        p, d = _axis(layer.padding, axis), _axis(dilation, axis)
        want = d * (k - 1) + (1 - s if ceil_mode else 0)
        if 2 * p != want:
            return False
    return True


class SamePadded(nn.Module):
    """A convolution or max pool behind TF-"same" padding (timm's ``pad_same``): ``ceil(n / s)``."""

    def __init__(self, layer: nn.Module) -> None:
        super().__init__()
        layer.padding = 0 if isinstance(layer, nn.MaxPool2d) else (0, 0)
        self.layer = layer
        self.fill = float("-inf") if isinstance(layer, nn.MaxPool2d) else 0.0

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        from timm.layers import pad_same

        layer = self.layer
        pair = (lambda v: (_axis(v, 0), _axis(v, 1)))
        return layer(pad_same(x, pair(layer.kernel_size), pair(layer.stride), pair(getattr(layer, "dilation", 1)),
                              value=self.fill))


def enforce_ceil_rule(net: nn.Module, model: str) -> None:
    """Wrap every strided layer that floors in :class:`SamePadded` (in place); refuse average
    pools that floor (padding them would change what they average)."""
    for name, layer in _downsamplers(net):
        if keeps_ceil_rule(layer):
            continue
        if isinstance(layer, nn.AvgPool2d):
            raise SpecError(f"timm model {model!r}: average pool {name} (kernel {layer.kernel_size}, stride "
                            f"{layer.stride}, padding {layer.padding}) does not keep the ceil size rule")
        parent, _, child = name.rpartition(".")
        setattr(net.get_submodule(parent) if parent else net, child, SamePadded(layer))


def _probe(net: nn.Module, model: str, in_chans: int, size: tuple[int, int]) -> Any:
    """A forward on the meta device (shapes only); a model that cannot run at ``size`` is refused."""
    try:
        with torch.no_grad():
            return net(torch.empty(1, in_chans, *size, device="meta"))
    except Exception as error:  # noqa: BLE001 - fixed-size models (ViT & co.) raise many kinds
        raise SpecError(f"timm model {model!r} cannot run on a {size[0]}x{size[1]} input (it may need a fixed "
                        f"input size): {type(error).__name__}: {error}") from None


def _input_sizes(net: nn.Module, layers: list[tuple[str, nn.Module]], model: str, in_chans: int) -> dict[str, tuple[int, int]]:
    """Spatial size each layer reads in a meta-device forward at the first probe size."""
    seen: dict[str, tuple[int, int]] = {}

    def recorder(name: str):
        def record(_module: nn.Module, args: tuple[Any, ...]) -> None:
            seen.setdefault(name, tuple(args[0].shape[-2:]))
        return record

    hooks = [layer.register_forward_pre_hook(recorder(name)) for name, layer in layers]
    try:
        _probe(net, model, in_chans, PROBE_SIZES[0])
    finally:
        for hook in hooks:
            hook.remove()
    return seen


@lru_cache(maxsize=64)
def horizontal_only_plan(model: str, in_chans: int, indices: tuple[int, ...],
                         octaves: int = 2) -> tuple[tuple[str, Stride], ...]:
    """The lidar rule, as the paper does for EfficientNet: the first ``octaves`` octaves of
    downsampling become horizontal-only. Returns ``(layer name, new stride)`` pairs (found on the
    meta device, cached); :func:`adapted_encoder` applies them.

    The downsampling layers are the strided ``Conv2d`` / ``MaxPool2d`` / ``AvgPool2d`` modules; the
    ones that read the same resolution form one *step* (a block's main path and its strided
    shortcut). Steps are taken in forward order; a step of stride ``s`` covers ``log2 s`` octaves,
    and each of its layers gets the row stride ``s / 2^k`` for the ``k`` octaves it still covers
    (ResNet: the stem conv and the max pool; MobileNetV3 / EfficientNet: the stem and the first
    strided depthwise conv; ConvNeXt: the 4x4 patchify stem alone). Refused (:class:`SpecError`)
    when a step's stride is not square and a power of two, or when its layers disagree.
    """
    with torch.device("meta"):
        net = _create(model, in_chans, indices)
    layers = _downsamplers(net)
    sizes = _input_sizes(net, layers, model, in_chans)
    steps: list[tuple[tuple[int, int], list[tuple[str, nn.Module]]]] = []
    for name, layer in layers:
        if name not in sizes:
            continue  # not on the forward path
        if steps and steps[-1][0] == sizes[name]:
            steps[-1][1].append((name, layer))
        else:
            steps.append((sizes[name], [(name, layer)]))
    plan: list[tuple[str, Stride]] = []
    remaining = octaves
    for _, step in steps:
        if remaining == 0:
            break
        strides = {(_axis(m.stride, 0), _axis(m.stride, 1)) for _, m in step}
        if len(strides) != 1:
            raise SpecError(f"timm model {model!r}: the downsampling layers {[n for n, _ in step]} read the same "
                            f"input with different strides {sorted(strides)}; the horizontal-only rule cannot apply")
        sh, sw = strides.pop()
        if sh != sw or sh & (sh - 1):
            raise SpecError(f"timm model {model!r}: {step[0][0]} has stride ({sh}, {sw}); the horizontal-only rule "
                            f"needs square power-of-two strides")
        covered = min(remaining, int(math.log2(sh)))
        plan += [(name, (sh >> covered, sw)) for name, _ in step]
        remaining -= covered
    if remaining:
        raise SpecError(f"timm model {model!r} downsamples fewer than {octaves} octaves with strided convolutions "
                        f"or pools; the horizontal-only rule cannot apply")
    return tuple(plan)


def drop_unused_blocks(net: nn.Module) -> None:
    """timm's MobileNet/EfficientNet feature classes run every block, also those past the last
    tap, whose weights then get no gradient: cut ``blocks`` after the last tapped one."""
    last = net.feature_info.module_name()[-1]
    head, _, index = last.partition(".")
    blocks = getattr(net, "blocks", None)
    if head == "blocks" and isinstance(blocks, nn.Sequential) and index.isdigit():
        net.blocks = blocks[: int(index) + 1]


def adapted_encoder(model: str, in_chans: int, indices: tuple[int, ...], horizontal_octaves: int) -> nn.Module:
    """The timm feature extractor with both adaptations, on the current default device."""
    plan = horizontal_only_plan(model, in_chans, indices, horizontal_octaves) if horizontal_octaves else ()
    net = _create(model, in_chans, indices)
    drop_unused_blocks(net)
    for name, stride in plan:
        net.get_submodule(name).stride = stride
    enforce_ceil_rule(net, model)
    return net


def expected_stride(reduction: int, horizontal_octaves: int) -> Stride:
    """A tap's stride ``(rows, cols)`` after the first octaves became horizontal-only."""
    return (max(reduction >> horizontal_octaves, 1), reduction)


_SPEC_CACHE = SpecCache("timm_specs")


def _timm_version() -> str:
    """timm's installed version, without importing timm."""
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("timm")
    except PackageNotFoundError:
        return "absent"


@lru_cache(maxsize=64)
def timm_features(model: str, in_chans: int, out_indices: tuple[int, ...] | None,
                  horizontal_octaves: int) -> TimmFeatures:
    """The static side (:func:`derive_features`), cached in memory and on disk
    (:mod:`pyfu_registry.spec_cache`), so that a later process validates without importing timm.
    The key holds the timm and torch versions and a digest of this file; refusals are not cached."""
    key = {"model": model, "in_chans": in_chans, "out_indices": None if out_indices is None else list(out_indices),
           "horizontal_octaves": horizontal_octaves, "timm": _timm_version(), "torch": torch.__version__,
           "code": source_digest(__file__)}
    cached = _SPEC_CACHE.get(key)
    if cached is not None:
        features = _cached_features(cached)
        if features is not None:
            return features
        _SPEC_CACHE.refuse(key, "is not a list of taps (int indices, positive channels, 2-int strides)")
    features = derive_features(model, in_chans, out_indices, horizontal_octaves)
    _SPEC_CACHE.put(key, {"indices": list(features.indices), "channels": list(features.channels),
                          "strides": [list(s) for s in features.strides]})
    return features


def _cached_features(cached: Any) -> TimmFeatures | None:
    """A cache entry as :class:`TimmFeatures` when it has the declared types and agreeing lengths, else None."""
    def ints(value: Any, low: int) -> bool:
        return isinstance(value, list) and all(type(v) is int and v >= low for v in value)

    if not isinstance(cached, dict) or set(cached) != {"indices", "channels", "strides"}:
        return None
    indices, channels, strides = cached["indices"], cached["channels"], cached["strides"]
    if not (ints(indices, 0) and ints(channels, 1) and isinstance(strides, list)
            and all(ints(s, 1) and len(s) == 2 for s in strides)
            and len(indices) == len(channels) == len(strides) > 0):
        return None
    return TimmFeatures(tuple(indices), tuple(channels), tuple((s[0], s[1]) for s in strides))


def derive_features(model: str, in_chans: int, out_indices: tuple[int, ...] | None,
                    horizontal_octaves: int) -> TimmFeatures:
    """Taps from ``feature_info``, checked by a meta-device probe (imports timm, builds on meta)."""
    table = feature_table(model, in_chans)
    indices = out_indices if out_indices is not None else default_indices(model, table)
    if indices[-1] >= len(table):
        raise SpecError(f"out_indices {list(indices)}: timm model {model!r} has {len(table)} feature_info entries "
                        f"(0..{len(table) - 1}, reductions {[r for _, r in table]})")
    channels = tuple(table[i][0] for i in indices)
    strides = tuple(expected_stride(table[i][1], horizontal_octaves) for i in indices)
    with torch.device("meta"):
        net = adapted_encoder(model, in_chans, indices, horizontal_octaves).eval()
        for size in PROBE_SIZES:
            outs = _probe(net, model, in_chans, size)
            got = [(int(o.shape[1]), tuple(o.shape[-2:])) for o in outs]
            want = [(c, output_size(size, s)) for c, s in zip(channels, strides)]
            if got != want:
                rule = "horizontal-only and ceil rules" if horizontal_octaves else "ceil rule"
                raise SpecError(f"timm model {model!r} does not follow the {rule} here: for input {size[0]}x{size[1]} "
                                f"its taps are {got}, expected {want} (channels, size); it downsamples with layers "
                                f"the rules do not cover")
    return TimmFeatures(tuple(indices), channels, strides)


# --------------------------------------------------------------------------- weights


def _canonical(key: str) -> str:
    # timm's feature wrappers may flatten ``stages.0`` into ``stages_0``: match keys with the two alike.
    return key.replace("_", ".")


def _read_weights(path: Path) -> dict[str, torch.Tensor]:
    if path.suffix == ".safetensors":
        from safetensors.torch import load_file  # a timm dependency; a tensors-only format

        return load_file(str(path))
    from pyfu_registry.weights import read_state_dict  # torch.load(weights_only=True), unwrapped

    return read_state_dict(path)


def load_encoder_weights(encoder: nn.Module, path: str, model: str, in_chans: int) -> None:
    """Load a local timm state dict (the whole classification model's) into the feature encoder.

    Keys of removed parts (classifier, stages past the last tap) are ignored; every encoder
    tensor must be covered; a stem with other input channels than the file's is adapted with
    timm's ``adapt_input_conv``. Errors name the file and the model.
    """
    file = Path(path).expanduser()
    if not file.is_file():
        raise PluginError(f"weights file {file} for timm model {model!r} does not exist")
    try:
        state = _read_weights(file)
    except PluginError:
        raise
    except Exception as error:  # noqa: BLE001 - unreadable or unsafe file
        raise PluginError(f"weights file {file} cannot be read safely: {error}") from None
    from timm.models import adapt_input_conv

    own = encoder.state_dict()
    by_canonical = {_canonical(k): k for k in own}
    loadable: dict[str, torch.Tensor] = {}
    mismatched = []
    for key, value in state.items():
        target = by_canonical.get(_canonical(key.removeprefix("module.")))
        if target is None:
            continue  # classifier, head and stages the encoder does not keep
        want = own[target].shape
        if value.shape != want and value.dim() == 4 and value.shape[0] == want[0] and value.shape[2:] == want[2:]:
            value = adapt_input_conv(in_chans, value)
        if value.shape != want:
            mismatched.append(f"{key} {tuple(value.shape)} vs {tuple(want)}")
            continue
        loadable[target] = value
    missing = [k for k in own if k not in loadable and not k.endswith("num_batches_tracked")]
    if missing or mismatched:
        raise PluginError(f"weights file {file} does not fit timm model {model!r} (in_chans={in_chans}): "
                          f"{len(missing)} encoder tensors missing ({', '.join(missing[:4])}"
                          f"{' ...' if len(missing) > 4 else ''}), {len(mismatched)} of another shape "
                          f"({', '.join(mismatched[:3])})")
    encoder.load_state_dict(loadable, strict=False)


# --------------------------------------------------------------------------- the plugins' common side


class TimmBackboneNet(nn.Module):
    """timm encoder taps -> two-way FPN -> semantic head (``final``) -> 1x1 classifier (``logits``)."""

    def __init__(self, params: TimmParams, input_spec: BackboneInput, features: TimmFeatures,
                 horizontal_octaves: int) -> None:
        super().__init__()
        self.encoder = adapted_encoder(params.model, params.in_chans, features.indices, horizontal_octaves)
        if params.weights:
            load_encoder_weights(self.encoder, params.weights, params.model, params.in_chans)
        levels = len(features.indices)
        self.fpn = TwoWayFPN(features.channels, params.fpn_channels, params.norm)
        self.head = SemanticHead([params.fpn_channels] * levels, params.head_channels,
                                 min(params.dpc_levels, levels), params.norm)
        self.classifier = nn.Conv2d(self.head.out_channels, input_spec.num_classes, 1)

    def forward(self, x: torch.Tensor) -> BackboneFeatures:
        taps = self.encoder(x)
        final = self.head(self.fpn(taps))
        logits = F.interpolate(self.classifier(final), size=x.shape[-2:], mode="bilinear", align_corners=False)
        return BackboneFeatures(tuple(taps), final, logits)


class TimmBackbone:
    """Static and runtime side of the timm plugins; mixed in before a kind base.

    ``horizontal_octaves``: how many octaves of downsampling become horizontal-only (lidar: 2).
    """

    horizontal_octaves: int = 0

    def features(self, params: TimmParams, input_spec: BackboneInput) -> TimmFeatures:
        if params.in_chans != input_spec.channels:
            raise SpecError(f"in_chans={params.in_chans} but the input has {input_spec.channels} channels")
        return timm_features(params.model, params.in_chans, params.out_indices, self.horizontal_octaves)

    def output_spec(self, params: TimmParams, input_spec: BackboneInput) -> BackboneSpec:
        features = self.features(params, input_spec)
        pyramid = tuple(FeatureSpec(c, s) for c, s in zip(features.channels, features.strides))
        return BackboneSpec(
            pyramid=pyramid,
            final=FeatureSpec(len(pyramid) * params.head_channels, pyramid[0].stride),
            logits=FeatureSpec(input_spec.num_classes, (1, 1)),
        )

    def build(self, params: TimmParams, input_spec: BackboneInput) -> nn.Module:
        return TimmBackboneNet(params, input_spec, self.features(params, input_spec), self.horizontal_octaves)
