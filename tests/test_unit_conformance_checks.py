"""One conformance check as a result, by hand: a broken promise, a skip and a crash each become
the result they should (never an exception), the thread count is put back, and the helpers that
word the messages."""

from __future__ import annotations

import torch
from torch import nn

from pyfu_registry.conformance import checks, run_checks
from pyfu_registry.conformance.checks import Check, CheckSkipped, PromiseBroken
from pyfu_registry.interfaces import FusionBlock, PluginParams


def _run(body) -> checks.CheckResult:
    return Check("demo", "the demo promise", body, ("fusion_block",))(object())


def test_a_kept_promise_passes_with_the_checks_message() -> None:
    result = _run(lambda subject: "all good")
    assert (result.name, result.passed, result.message, result.detail, result.skipped) == ("demo", True, "all good",
                                                                                          "", False)
    assert result.seconds >= 0


def test_a_broken_promise_fails_with_its_words_and_a_crash_with_the_promise_and_traceback() -> None:
    def broken(subject):
        raise PromiseBroken("got 3 channels, expected 4")

    result = _run(broken)
    assert (result.passed, result.message, result.detail) == (False, "got 3 channels, expected 4", "")

    def crash(subject):
        raise KeyError("oops")

    result = _run(crash)
    assert not result.passed and result.message == "the demo promise: raised KeyError: 'oops'"
    assert result.detail.startswith("Traceback") and "KeyError: 'oops'" in result.detail


def test_a_skip_passes_and_says_why() -> None:
    def skip(subject):
        raise CheckSkipped("onnx is not installed")

    result = _run(skip)
    assert (result.passed, result.skipped, result.message, result.detail) == (True, True, "onnx is not installed", "")


def test_the_check_runs_on_one_thread_and_puts_the_count_back() -> None:
    before = torch.get_num_threads()
    seen = []

    def body(subject):
        seen.append(torch.get_num_threads())
        raise RuntimeError("fails")

    _run(body)
    assert seen == [1] and torch.get_num_threads() == before
    assert Check("x", "p", body, ("head",)).applies_to("head") and not Check("x", "p", body, ("head",)).applies_to("logger")


def test_the_message_helpers() -> None:
    assert checks._hw((3, 5.0)) == "3×5"
    assert checks._max_diff(torch.tensor([1.0, 2.0]), torch.tensor([1.5, 4.0])) == 2.0
    assert checks._max_diff(torch.zeros(0), torch.zeros(0)) == 0.0
    assert checks._limited([f"p{i}" for i in range(8)]) == "p0; p1; p2; p3; p4; p5; … 2 more"
    assert checks._limited(["a", "b"], most=2) == "a; b" and checks._limited(["a", "b", "c"], most=2) == "a; b; … 1 more"
    assert checks._joined(["x", "y"]) == "x; y"



class Block(FusionBlock[PluginParams]):
    """A fusion block whose forward is a function of the test (its promise: 16 channels, same grid)."""

    name = "scripted"
    forward = staticmethod(lambda x: torch.zeros(x.shape[0], 16, *x.shape[-2:]))

    def build(self, params, input_spec) -> nn.Module:
        forward = self.forward

        class Module(nn.Module):
            def __init__(self) -> None:
                super().__init__()
                self.weight = nn.Parameter(torch.ones(1))

            def forward(self, x):
                return forward(x) * self.weight

        return Module()


def _scripted(forward, check: str):
    block = type("Scripted", (Block,), {"forward": staticmethod(forward)})
    return run_checks(block, checks=[check]).result(check)


def test_a_kept_promise_names_both_cases() -> None:
    result = _scripted(Block.forward, "output_shapes")
    assert result.passed and "input 17×17 and input 10×13" in result.message


def test_a_lie_at_the_second_size_only_is_found() -> None:
    def nan_at_13(x):
        out = torch.zeros(x.shape[0], 16, *x.shape[-2:])
        return out / 0 if x.shape[-1] == 13 else out

    result = _scripted(nan_at_13, "finite_outputs")
    assert not result.passed and "10×13" in result.message


def test_an_input_changed_in_place_is_named_with_how_much() -> None:
    def adds_one(x):
        x.data.add_(1.5)  # through .data: the version counter does not see it, the values do
        return torch.zeros(x.shape[0], 16, *x.shape[-2:])

    result = _scripted(adds_one, "inputs_unchanged")
    assert not result.passed and "input tensor 0 (2×24×17×17) changed its values (by up to 1.5)" in result.message


def test_an_output_of_another_dtype_is_named() -> None:
    result = _scripted(lambda x: torch.zeros(x.shape[0], 16, *x.shape[-2:], dtype=torch.float64), "output_dtype")
    assert not result.passed and "float64" in result.message and "float32" in result.message


def test_a_build_that_returns_no_module_fails_naming_what_it_returned() -> None:
    class Listed(Block):
        def build(self, params, input_spec):
            return [nn.Identity()]

    result = run_checks(Listed, checks=["output_shapes"]).result("output_shapes")
    assert not result.passed and result.message == "build() returned list, not a torch.nn.Module"
