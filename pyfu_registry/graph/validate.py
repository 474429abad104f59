"""Static validation: propagate specs through the PyFu graph before any weight exists.

The result is a :class:`GraphPlan`: every plugin resolved with parsed parameters and every
edge's spec. Problems are collected (not raised one by one) and reported together, each naming
its recipe path (kept as keys and indices, formatted once in :class:`~pyfu_registry.errors.Problem`)
and the two sides that disagree.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from pydantic import ValidationError

from ..contracts import spec_breaches
from ..data.config import DATASET_NUM_CLASSES
from ..errors import PluginError, Problem, PyfuError, RecipeError, RecipePath, SpecError
from ..recipe.paths import format_path
from ..interfaces import KINDS, PluginParams
from ..recipe.loader import param_problems
from ..recipe.schema import FusionConfig, LateFusionConfig, PluginRef, Recipe
from ..registry import PluginInfo, Registry, get_registry
from ..specs import (BackboneInput, BackboneSpec, Crop, FeatureSpec, FusionBlockInput, GraphInput, HeadInput,
                     HeadSpec, Stride)


@dataclass(frozen=True)
class ResolvedPlugin:
    """A recipe's plugin reference, resolved: where it was named, the plugin, its parameters."""

    path: RecipePath
    info: PluginInfo
    params: PluginParams

    @property
    def where(self) -> str:
        """The recipe path as users write it, for messages."""
        return format_path(self.path)


@dataclass(frozen=True)
class FusionModulePlan:
    """One fusion module: which tensors it fuses, how each reaches the output grid, its block.

    ``primary_source`` / ``secondary_source`` name the tensors (``lidar_backbone.pyramid[0]``,
    ``camera_backbone.final``, ``head``, ``previous`` = the late-fusion module before it). A
    backbone tensor is moved onto the grid (lidar: cropped and resampled from its stride; camera:
    sampled through the projection mapping); ``head`` and ``previous`` are on the grid already.
    ``align_channels``: the IRB's output width for the secondary input, None where it has no
    IRB (the head's features in the authors' second late-fusion module).
    """

    name: str
    path: RecipePath
    primary_source: str
    primary: FeatureSpec
    secondary_source: str
    secondary: FeatureSpec
    align_channels: int | None
    channels: int
    grid_stride: Stride
    block: ResolvedPlugin
    block_input: FusionBlockInput

    @property
    def primary_on_grid(self) -> bool:
        """The primary input is on the output grid already (no crop, no resampling)."""
        return not self.primary_source.startswith("lidar_backbone.")

    @property
    def secondary_is_camera(self) -> bool:
        """The secondary input is camera features (sampled through the projection mapping)."""
        return self.secondary_source.startswith("camera_backbone.")

    @property
    def secondary_on_grid(self) -> bool:
        """The secondary input is on the output grid already."""
        return self.secondary_source in ("head", "previous")


@dataclass
class GraphPlan:
    """Everything the resolver needs to assemble the model, all checked statically."""

    recipe: Recipe
    graph_input: GraphInput
    num_classes: int
    lidar: ResolvedPlugin
    lidar_input: BackboneInput
    lidar_spec: BackboneSpec
    camera: ResolvedPlugin | None = None
    camera_input: BackboneInput | None = None
    camera_spec: BackboneSpec | None = None
    levels: list[FusionModulePlan] = field(default_factory=list)
    head: ResolvedPlugin | None = None
    head_input: HeadInput | None = None
    head_spec: HeadSpec | None = None
    neck_channels: int | None = None
    late: list[FusionModulePlan] = field(default_factory=list)
    classifier_input: FeatureSpec | None = None

    @property
    def variant(self) -> str:
        """Which ablation the recipe describes: lidar_only, late_fusion, pfb or pfb_pfh."""
        if not self.levels:
            return "late_fusion" if self.late else "lidar_only"
        return "pfb_pfh" if self.late else "pfb"

    @property
    def crop(self) -> Crop:
        return self.graph_input.crop

    @property
    def grids(self) -> tuple[Stride, ...]:
        """The distinct output grids of the fusion modules, PFB levels first: one pooled mapping each."""
        return tuple(dict.fromkeys(m.grid_stride for m in (*self.levels, *self.late)))


class _Validator:
    """Collects problems while walking the graph; one instance per validation."""

    def __init__(self, recipe: Recipe, registry: Registry) -> None:
        self.recipe = recipe
        self.registry = registry
        self.problems: list[Problem] = []

    def problem(self, path: RecipePath, message: str, hint: str = "") -> None:
        """Record a problem once (both late-fusion modules resolve the one ``late_fusion.block``)."""
        problem = Problem(path, message, hint)
        if problem not in self.problems:
            self.problems.append(problem)

    def resolve(self, kind: str, ref: PluginRef, path: RecipePath) -> ResolvedPlugin | None:
        try:
            info = self.registry.get(kind, ref.name)
        except PluginError as error:
            others = [k for k in KINDS if k != kind and ref.name.rpartition(":")[2] in self.registry.names(k)]
            hint = f"{ref.name!r} is a {others[0]}, not a {kind}" if others else ""
            self.problem((*path, "name"), str(error), hint)
            return None
        try:
            params = info.plugin.parse_params(ref.params)
        except ValidationError as error:
            for p in param_problems(error, info.plugin.Params, prefix=(*path, "params")):
                message, _, suggestion = p.message.partition("; did you mean ")
                suggestion = f"; did you mean {suggestion}" if suggestion else ""
                self.problem(p.at, f"{message} of plugin {info.qualified_name}{suggestion}",
                             f"see `pyfu plugins show {self.registry_name(info)}` for its options")
            return None
        return ResolvedPlugin(path, info, params)

    def registry_name(self, info: PluginInfo) -> str:
        """The shortest name that means ``info``: bare, unless another plugin owns the bare name."""
        try:
            return info.name if self.registry.get(info.kind, info.name) is info else info.qualified_name
        except PluginError:  # the bare name is taken twice
            return info.qualified_name

    def spec(self, resolved: ResolvedPlugin, input_spec: object) -> object | None:
        """The plugin's declared output spec, or None (with problems) when it refuses or breaks its kind's promise."""
        info = resolved.info
        try:
            spec = info.plugin.output_spec(resolved.params, input_spec)  # type: ignore[attr-defined]
        except SpecError as error:
            self.problem(resolved.path, f"{info.qualified_name} refuses its input {input_spec}: {error}")
            return None
        except Exception as error:  # noqa: BLE001 - a plugin's static side must not crash validation
            self.problem(resolved.path, f"{info.qualified_name}.output_spec raised {type(error).__name__}: {error}")
            return None
        breaches = spec_breaches(info.kind, spec, input_spec)  # type: ignore[arg-type]
        for breach in breaches:
            self.problem(resolved.path, f"{info.qualified_name} declares an output its kind does not allow: {breach}")
        return None if breaches else spec


def _fusion_module(v: _Validator, name: str, path: RecipePath, grid: Stride, block_ref: PluginRef,
                   primary: tuple[str, FeatureSpec], secondary: tuple[str, FeatureSpec], *, align: bool,
                   channels: int | None) -> FusionModulePlan | None:
    """Plan one fusion module: concat(primary, aligned secondary) -> block -> its output width
    (``channels``, or ``model.fusion_module.width`` x the concatenation)."""
    config = v.recipe.model.fusion_module
    block = v.resolve("fusion_block", block_ref, (*path, "block"))
    if block is None:
        return None
    align_channels = None
    if align:
        align_channels = primary[1].channels if config.align.channels == "primary" else config.align.channels
    concat = primary[1].channels + (align_channels or secondary[1].channels)
    out = channels or max(int(round(config.width * concat)), 1)
    block_input = FusionBlockInput(FeatureSpec(concat, grid), out, primary[1].channels)
    if v.spec(block, block_input) is None:
        return None
    return FusionModulePlan(name, path, primary[0], primary[1], secondary[0], secondary[1], align_channels, out,
                            grid, block, block_input)


def _check_grids(v: _Validator, fusion: FusionConfig, lidar_spec: BackboneSpec) -> list[Stride]:
    """Each level's output grid: no coarser than its lidar tap, a multiple of the finer level's."""
    grids: list[Stride] = [tuple(level.grid_stride) for level in fusion.levels]  # type: ignore[misc]
    for k, grid in enumerate(grids):  # positive by the schema
        path = ("model", "fusion", "levels", k, "grid_stride")
        if k < len(lidar_spec.pyramid):
            tap = lidar_spec.pyramid[k]
            if grid[0] > tap.stride[0] or grid[1] > tap.stride[1]:
                v.problem(path, f"output grid stride {list(grid)} is coarser than the lidar tap "
                                f"model.lidar_backbone pyramid[{k}] ({tap})",
                          "fusion modules upsample lidar features; use a grid stride <= the tap's stride per axis")
        if k:
            prev = grids[k - 1]
            if any(g < p or g % p for g, p in zip(grid, prev)):
                v.problem(path, f"grid stride {list(grid)} must be a multiple (per axis) of level {k - 1}'s "
                                f"{list(prev)}: levels go from fine to coarse for the two-way aggregation")
    return grids


def validate_recipe(recipe: Recipe, registry: Registry | None = None) -> GraphPlan:
    """Check the whole graph of ``recipe`` from specs alone; raises :class:`RecipeError`."""
    registry = registry or get_registry()
    v = _Validator(recipe, registry)
    model, data = recipe.model, recipe.data
    crop = data.overlap.crop()
    graph_input = GraphInput((data.range_image.height, data.range_image.width),
                             (data.camera_image.height, data.camera_image.width), crop)
    if not crop.fits(graph_input.range_hw):
        v.problem(("data", "overlap"), f"overlap crop {crop.height}x{crop.width} at ({crop.top}, {crop.left}) does not fit "
                                  f"the {graph_input.range_hw[0]}x{graph_input.range_hw[1]} range image (data.range_image)")
    expected_classes = DATASET_NUM_CLASSES.get(data.dataset)
    if expected_classes is not None and model.num_classes != expected_classes:
        v.problem(("model", "num_classes"), f"{model.num_classes} classes, but data set {data.dataset!r} (data.dataset) "
                                       f"has {expected_classes} (ignore class included)")

    lidar = v.resolve("lidar_backbone", model.lidar_backbone, ("model", "lidar_backbone"))
    lidar_input = BackboneInput(graph_input.range_channels, model.num_classes)
    lidar_spec = v.spec(lidar, lidar_input) if lidar else None

    camera = camera_input = camera_spec = None
    if model.camera_backbone is not None:
        camera = v.resolve("camera_backbone", model.camera_backbone, ("model", "camera_backbone"))
        camera_input = BackboneInput(graph_input.camera_channels, model.camera_backbone.num_classes or model.num_classes)
        camera_spec = v.spec(camera, camera_input) if camera else None

    needs_camera = model.fusion is not None or model.late_fusion is not None
    if needs_camera and model.camera_backbone is None:
        v.problem(("model", "camera_backbone"), "missing: model.fusion and model.late_fusion fuse camera features",
                  "name a camera backbone, or remove model.fusion / model.late_fusion for a lidar-only model")
    if model.fusion is not None and model.head is None:
        v.problem(("model", "head"), "missing: the Pyramid Fusion Backbone (model.fusion) needs a head",
                  "use head: {name: pyramid_fusion} or {name: lidar_semantic}")
    if model.head is not None and model.fusion is None:
        v.problem(("model", "head"), "a head aggregates the Pyramid Fusion Backbone's levels, but model.fusion is absent")

    plan = None
    if isinstance(lidar_spec, BackboneSpec) and lidar is not None:
        plan = GraphPlan(recipe, graph_input, model.num_classes, lidar, lidar_input, lidar_spec,
                         camera, camera_input, camera_spec if isinstance(camera_spec, BackboneSpec) else None)
        if plan.camera_spec is not None:
            _plan_fusion(v, plan)
    if plan is None or plan.camera_spec is None:
        _resolve_remaining(v, recipe)
    _check_stages(v, recipe)
    _check_backbone_classes(v, recipe)
    _check_train(v, recipe)
    if model.late_fusion is not None and model.late_fusion.grid_stride is not None and model.fusion is not None:
        v.problem(("model", "late_fusion", "grid_stride"), "is used only for late fusion alone: with model.fusion the "
                                                   "late-fusion modules work on the finest PFB level's grid",
                  "remove model.late_fusion.grid_stride, or set model.fusion.levels[0].grid_stride")
    if v.problems or plan is None:
        problems = recipe.annotate_origins(v.problems) or [Problem(("model",), "the graph could not be planned")]
        raise RecipeError(problems, recipe.label)
    return plan


def _plan_fusion(v: _Validator, plan: GraphPlan) -> None:
    """PFB levels, neck, head and late fusion, given both backbone specs."""
    model = plan.recipe.model
    lidar_spec, camera_spec = plan.lidar_spec, plan.camera_spec
    assert camera_spec is not None
    head_features: FeatureSpec | None = None
    finest: Stride | None = None
    if model.fusion is not None:
        fusion = model.fusion
        levels = len(fusion.levels)
        for side, spec in (("model.lidar_backbone", lidar_spec), ("model.camera_backbone", camera_spec)):
            if len(spec.pyramid) < levels:
                v.problem(("model", "fusion", "levels"), f"{levels} levels, but {side} provides only {len(spec.pyramid)} "
                                                 f"pyramid taps ({', '.join(map(str, spec.pyramid))})")
        if levels < 1:
            v.problem(("model", "fusion", "levels"), "the Pyramid Fusion Backbone needs at least one level")
        if v.problems:
            return
        grids = _check_grids(v, fusion, lidar_spec)
        for k, (level, grid) in enumerate(zip(fusion.levels, grids)):
            module = _fusion_module(v, f"pfb.level{k}", ("model", "fusion", "levels", k), grid, level.block,
                                    (f"lidar_backbone.pyramid[{k}]", lidar_spec.pyramid[k]),
                                    (f"camera_backbone.pyramid[{k}]", camera_spec.pyramid[k]),
                                    align=True, channels=fusion.channels)
            if module:
                plan.levels.append(module)
        if len(plan.levels) != levels:
            return
        plan.neck_channels = _check_neck(v, fusion, plan.levels)
        if plan.neck_channels is None or model.head is None:
            return
        head = v.resolve("head", model.head, ("model", "head"))
        if head is None:
            return
        plan.head = head
        plan.head_input = HeadInput(tuple(FeatureSpec(plan.neck_channels, g) for g in grids))
        head_spec = v.spec(head, plan.head_input)
        if not isinstance(head_spec, HeadSpec):
            return
        plan.head_spec = head_spec
        head_features, finest = head_spec.features, grids[0]
        if not head_spec.late_fusion:
            if model.late_fusion is not None:
                v.problem(("model", "late_fusion"), f"is configured, but head {head.info.qualified_name} does not "
                                               "request late fusion", "remove model.late_fusion (set it to null)")
            plan.classifier_input = head_features
            return
    elif model.late_fusion is None:
        return  # a camera backbone without fusion (its stage alone): no fusion network to plan
    _plan_late_fusion(v, plan, head_features, finest)


def _plan_late_fusion(v: _Validator, plan: GraphPlan, head_features: FeatureSpec | None, finest: Stride | None) -> None:
    """The late-fusion modules in the recipe's order (one module, lidar + camera ``final``, without a PFB)."""
    model, lidar_spec, camera_spec = plan.recipe.model, plan.lidar_spec, plan.camera_spec
    assert camera_spec is not None
    late = model.late_fusion or LateFusionConfig()
    path: RecipePath = ("model", "late_fusion")
    lidar_final = ("lidar_backbone.final", lidar_spec.final)
    camera_final = ("camera_backbone.final", camera_spec.final)
    grid: Stride = finest or tuple(late.grid_stride or (1, 1))  # type: ignore[assignment]

    def module(name: str, primary: tuple[str, FeatureSpec], secondary: tuple[str, FeatureSpec],
               align: bool = True) -> FusionModulePlan | None:
        return _fusion_module(v, name, path, grid, late.block, primary, secondary, align=align, channels=late.channels)

    if head_features is None or late.order == "decoders_first":
        first = module("late_fusion.decoders", lidar_final, camera_final)
        second = None if head_features is None or first is None else \
            module("late_fusion.pyramid", ("previous", FeatureSpec(first.channels, grid)),
                   ("head", head_features), align=False)
    else:
        first = module("late_fusion.camera", ("head", head_features), camera_final)
        second = None if first is None else \
            module("late_fusion.lidar", ("previous", FeatureSpec(first.channels, grid)), lidar_final)
    planned = [m for m in (first, second) if m is not None]
    if len(planned) == (1 if head_features is None else 2):
        plan.late = planned
        plan.classifier_input = FeatureSpec(planned[-1].channels, grid)


def _check_neck(v: _Validator, fusion: FusionConfig, levels: list[FusionModulePlan]) -> int | None:
    """The two-way FPN's width; without laterals the fused levels must share one width (None: a problem)."""
    neck = fusion.neck
    if neck.laterals:
        return neck.channels or levels[0].channels
    widths = sorted({m.channels for m in levels})
    path = ("model", "fusion", "neck")
    if len(widths) > 1 or (neck.channels is not None and neck.channels != widths[0]):
        got = ", ".join(f"level {k}: {m.channels}" for k, m in enumerate(levels))
        v.problem(path, f"without laterals the fused levels enter the two-way FPN as they are, so they need one "
                        f"width{'' if neck.channels is None else f' equal to neck.channels {neck.channels}'}; got {got}",
                  "set model.fusion.neck.laterals: true, or a fixed width model.fusion.channels")
        return None
    return widths[0]


def _resolve_remaining(v: _Validator, recipe: Recipe) -> None:
    """Without both backbone specs the graph cannot be walked; still check every other plugin
    reference (names and parameters), so one run reports all of them."""
    model = recipe.model
    for k, level in enumerate(model.fusion.levels if model.fusion else []):
        v.resolve("fusion_block", level.block, ("model", "fusion", "levels", k, "block"))
    if model.head is not None:
        v.resolve("head", model.head, ("model", "head"))
    if model.late_fusion is not None:
        v.resolve("fusion_block", model.late_fusion.block, ("model", "late_fusion", "block"))


def _check_stages(v: _Validator, recipe: Recipe) -> None:
    model = recipe.model
    for i, stage in enumerate(recipe.train.stages):
        path = ("train", "stages", i)
        if stage.name == "camera" and model.camera_backbone is None:
            v.problem(path, "a camera stage needs model.camera_backbone")
        if stage.name == "fusion" and model.fusion is None and model.late_fusion is None:
            v.problem(path, "a fusion stage needs model.fusion or model.late_fusion (this recipe is lidar-only)")


def _camera_label_classes(v: _Validator, recipe: Recipe) -> int | None:
    """Classes of the camera labels the camera stage trains on (KITTI semantic or the data set's own)."""
    from ..data.label_config import load_label_config  # only recipes with a camera stage need it

    data = recipe.data
    name, path = ("cityscapes", ("data", "camera_root")) if data.camera_root else \
        (data.label_config or data.dataset, ("data", "label_config" if data.label_config else "dataset"))
    try:
        return load_label_config(name).num_classes
    except PyfuError as error:
        v.problem(path, f"the camera stage's label set cannot be read: {error}")
        return None


def _check_backbone_classes(v: _Validator, recipe: Recipe) -> None:
    """A backbone's own ``num_classes`` must be the label set its stage trains on: the point labels
    (``model.num_classes``) for the lidar, the camera labels for a camera stage."""
    model = recipe.model
    lidar_classes = model.lidar_backbone.num_classes
    if lidar_classes is not None and lidar_classes != model.num_classes:
        v.problem(("model", "lidar_backbone", "num_classes"), f"{lidar_classes} classes, but the lidar backbone trains on the "
                                                      f"point labels' {model.num_classes} (model.num_classes)",
                  "remove it (the lidar backbone always uses model.num_classes) or make the two equal")
    camera = model.camera_backbone
    if camera is None or not any(stage.name == "camera" for stage in recipe.train.stages):
        return
    expected = _camera_label_classes(v, recipe)
    given = camera.num_classes or model.num_classes
    if expected is not None and given != expected:
        source = "data.camera_root (KITTI semantic)" if recipe.data.camera_root else f"data set {recipe.data.dataset!r}"
        where = ("model", "camera_backbone", "num_classes") if camera.num_classes else ("model", "num_classes")
        v.problem(where, f"the camera backbone would predict {given} classes, but the camera stage trains on the "
                         f"camera labels of {source}, which have {expected} (ignore class included)",
                  f"set model.camera_backbone.num_classes: {expected}")


def _check_train(v: _Validator, recipe: Recipe) -> None:
    """Training settings that cannot work together, found before any stage starts."""
    train = recipe.train
    for k, ref in enumerate(train.loggers):  # names and parameters of the logger plugins
        v.resolve("logger", ref, ("train", "loggers", k))
    if train.precision == "fp16" and train.device.split(":")[0] == "cpu":
        v.problem(("train", "precision"), "fp16 needs a CUDA device (autocast + gradient scaler), but train.device is cpu",
                  "use bf16 or fp32 on the CPU")
