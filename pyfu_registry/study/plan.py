"""A study as a DAG: one node per distinct stage (by fingerprint) and one per (variant, seed) run.

The rows of a seed share their lidar and camera stages (same fingerprint), so a stage node
lists every run that needs it and is trained once; a run node depends on the stage nodes of its
recipe and evaluates the last one. Executors other than the in-process one (:mod:`.ray_executor`)
walk this graph.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from ..recipe.schema import Recipe
from ..train.stage_files import stage_files


@dataclass
class StageNode:
    """One stage to train in the store: its fingerprint (``key``), a recipe that names it, its upstream stages."""

    key: str
    name: str
    recipe: Recipe
    upstream: tuple[str, ...]
    runs: list[str] = field(default_factory=list)

    @property
    def label(self) -> str:
        """How progress lines name it: stage, short fingerprint, the runs that need it."""
        return f"stage {self.name} {self.key[:10]} ({', '.join(self.runs)})"


@dataclass
class RunNode:
    """One (variant, seed) run: its recipe, recipe digest and the stage keys it trains, in order."""

    variant: str
    seed: int
    recipe: Recipe
    sha: str
    stages: tuple[str, ...]

    @property
    def label(self) -> str:
        return f"{self.variant} seed {self.seed}"


def stage_cost(node: StageNode, parameters: dict[str, int] | None = None) -> int:
    """A stage's expected training work, up to a constant: iterations x batch size x the parameters
    of its recipe's model (counted on the meta device, once per model section in ``parameters``)."""
    import json

    import torch

    from ..graph.assemble import assemble
    from ..graph.validate import validate_recipe

    stage = next(s for s in node.recipe.train.stages if s.name == node.name)
    section = json.dumps(node.recipe.model.model_dump(mode="json"), sort_keys=True)
    cache = {} if parameters is None else parameters
    if section not in cache:
        with torch.device("meta"):
            model = assemble(validate_recipe(node.recipe), load_checkpoints=False)
            cache[section] = sum(p.numel() for p in model.parameters())
    return stage.iterations * stage.batch_size * cache[section]


def longest_first(stages: dict[str, StageNode]) -> list[str]:
    """The stage keys in an order to submit them: by depth in the DAG (so upstream comes first),
    and within a depth the most work first (:func:`stage_cost`), so that two workers do not end
    with the longest stage running alone while the other idles."""
    depth: dict[str, int] = {}
    for key, node in stages.items():  # insertion order is topological
        depth[key] = 1 + max((depth[u] for u in node.upstream), default=-1)
    parameters: dict[str, int] = {}
    cost = {key: stage_cost(node, parameters) for key, node in stages.items()}
    return sorted(stages, key=lambda key: (depth[key], -cost[key]))


def run_stage_keys(recipe: Recipe, store: Path, device_type: str) -> list[tuple[str, str]]:
    """``(stage name, fingerprint)`` of each of the recipe's stages in the store layout."""
    return [(stage.name, stage_files(recipe, i, store, store, device_type).fingerprint.digest)
            for i, stage in enumerate(recipe.train.stages)]


def plan_study(runs: list[tuple[str, int, Recipe, str]], store: Path, device_type: str
               ) -> tuple[dict[str, StageNode], list[RunNode]]:
    """Stage nodes (insertion order is a topological order) and run nodes of the missing runs."""
    stages: dict[str, StageNode] = {}
    nodes: list[RunNode] = []
    for variant, seed, recipe, sha in runs:
        label = f"{variant} seed {seed}"
        keys = run_stage_keys(recipe, store, device_type)
        for i, (name, key) in enumerate(keys):
            if key not in stages:
                upstream = (keys[i - 1][1],) if i > 0 and not recipe.train.stages[i].init_from else ()
                stages[key] = StageNode(key, name, recipe, upstream)
            stages[key].runs.append(label)
        nodes.append(RunNode(variant, seed, recipe, sha, tuple(k for _, k in keys)))
    return stages, nodes
