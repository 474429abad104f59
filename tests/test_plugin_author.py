"""The plugin author's path: ``Params`` stated once, as the kind's generic argument."""

from __future__ import annotations

from pydantic import Field
from torch import nn

from pyfu_registry.conformance import run_checks
from pyfu_registry.interfaces import FusionBlock, PluginParams
from pyfu_registry.specs import FusionBlockInput


class GateParams(PluginParams):
    hidden: int = Field(8, ge=1)


class Gate(FusionBlock[GateParams]):
    name = "gate"

    def build(self, params: GateParams, input_spec: FusionBlockInput) -> nn.Module:
        return nn.Conv2d(input_spec.features.channels, input_spec.out_channels, 1)


class ExplicitGate(Gate):
    name = "explicit_gate"
    Params = PluginParams  # an explicit Params still wins over the generic argument


def test_params_come_from_the_generic_argument_unless_set() -> None:
    assert Gate.Params is GateParams and Gate().parse_params({"hidden": 3}).hidden == 3
    assert ExplicitGate.Params is PluginParams
    report = run_checks(Gate, checks=["params_schema", "static_spec", "output_shapes"])
    assert report.passed, str(report)


def test_plugins_show_prints_the_bounds_of_each_parameter(capsys) -> None:
    from pyfu_registry.cli.main import main

    assert main(["plugins", "show", "irb"]) == 0
    rows = {line.split()[0]: line for line in capsys.readouterr().out.splitlines() if line.strip()}
    assert "bounds" in rows["name"] and ">= 1" in rows["repeats"]
