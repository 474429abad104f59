"""The run-time guard by hand, on tiny modules: when it checks (mode, a new size, dtype or autocast
state), what it checks (each axis, the batch, dtype, finiteness, inputs left alone), the reference
grid in its message, and which plugin :func:`first_nonfinite` names."""

from __future__ import annotations

import pytest
import torch
from torch import nn

from pyfu_registry.graph.guard import ContractBroken, ContractGuard, attach_guard, first_nonfinite, guards
from pyfu_registry.specs import FeatureSpec, HeadSpec


class Shaped(nn.Module):
    """Returns zeros of ``channels`` on the input's grid, or of a forced shape on chosen calls."""

    def __init__(self, channels: int = 3) -> None:
        super().__init__()
        self.channels = channels
        self.lie_on: set[int] = set()
        self.lie: tuple[int, ...] | None = None
        self.calls = 0

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        self.calls += 1
        if self.calls in self.lie_on and self.lie is not None:
            return torch.zeros(self.lie, dtype=x.dtype)
        return x[:, :1].expand(-1, self.channels, -1, -1) * 0


def _guarded(mode: str = "first", reference=None, channels: int = 3) -> tuple[Shaped, ContractGuard]:
    module = Shaped(channels)
    guard = ContractGuard("fusion_block", "liar", "fusion.levels[0].block", FeatureSpec(3), mode=mode,
                          reference=reference)
    attach_guard(module, guard)
    return module, guard


def test_first_mode_checks_each_new_size_dtype_and_autocast_state_once() -> None:
    module, guard = _guarded()
    x = torch.zeros(2, 4, 5, 6)
    module(x)
    module.lie_on, module.lie = {2}, (2, 3, 5, 7)
    module(x)  # the same case again: not checked (mode first)
    assert len(guard.checked) == 1
    module.lie_on = {3}
    with pytest.raises(ContractBroken, match=r"got 3 channels 5×7 \(stride 1x0\.857 instead of 1x1\)"):
        module(torch.zeros(2, 4, 5, 6).double())  # a new dtype is a new case
    module.lie_on = set()
    module(torch.zeros(2, 4, 3, 3))
    with torch.autocast("cpu", dtype=torch.bfloat16):
        module(x)
    assert len(guard.checked) == 3  # (5x6 fp32), (3x3 fp32), (5x6 fp32 under autocast)


def test_always_mode_checks_every_call_and_off_attaches_nothing() -> None:
    module, _ = _guarded("always")
    x = torch.zeros(2, 4, 5, 6)
    module(x)
    module.lie_on, module.lie = {2}, (2, 3, 5, 7)
    with pytest.raises(ContractBroken):
        module(x)
    off, _ = _guarded("off")
    off.lie_on, off.lie = {1}, (2, 3, 5, 7)
    off(x)  # never checked
    assert guards(off) == [] and len(guards(module)) == 1
    with pytest.raises(ValueError, match="guard mode must be one of"):
        attach_guard(nn.Identity(), ContractGuard("head", "h", "head", FeatureSpec(1), mode="sometimes"))


@pytest.mark.parametrize("lie, problem", [
    ((2, 3, 4, 6), "got 3 channels 4×6"),      # height only
    ((2, 3, 5, 5), "got 3 channels 5×5"),      # width only
    ((2, 4, 5, 6), "got 4 channels 5×6"),      # channels only
    ((1, 3, 5, 6), "batch of 2 in, batch of 1 out"),
])
def test_each_part_of_the_shape_promise_is_checked(lie, problem) -> None:
    module, _ = _guarded()
    module.lie_on, module.lie = {1}, lie
    with pytest.raises(ContractBroken) as error:
        module(torch.zeros(2, 4, 5, 6))
    message = str(error.value)
    assert problem in message
    assert message.startswith("plugin liar (fusion_block at fusion.levels[0].block) broke its declared output spec "
                              "at run time:\n- output: ")
    assert message.endswith("`pyfu check-plugin liar` shows every broken promise")


def test_dtype_and_partly_non_finite_outputs_are_refused() -> None:
    module, _ = _guarded("always")

    class Cast(nn.Module):
        def forward(self, x):
            return module(x).double()

    with pytest.raises(ContractBroken, match="dtype float64, expected float32"):
        attach_guard(Cast(), ContractGuard("fusion_block", "cast", "p", FeatureSpec(3), mode="always"))(
            torch.zeros(2, 4, 5, 6))

    class OneNan(nn.Module):
        def forward(self, x):
            y = torch.zeros(x.shape[0], 3, *x.shape[-2:])
            y[1, 2, 4, 5] = float("nan")
            return y

    nan = attach_guard(OneNan(), ContractGuard("fusion_block", "nan", "p", FeatureSpec(3), mode="always"))
    with pytest.raises(ContractBroken, match="1 of 180 values are not finite"):
        nan(torch.zeros(2, 4, 5, 6))
    bad_input = torch.zeros(2, 4, 5, 6)
    bad_input[0, 0, 0, 0] = float("inf")
    nan(bad_input)  # a non-finite input promises nothing about finiteness


def test_the_reference_grid_is_the_crop_and_named_with_the_input() -> None:
    module, _ = _guarded(reference=(10, 12))  # strides relative to a 10x12 crop: FeatureSpec(3) is 10x12
    with pytest.raises(ContractBroken, match=r"for input 10×12 \(input 5×6\), got 3 channels 5×6"):
        module(torch.zeros(2, 4, 5, 6))
    ok, _ = _guarded(reference=(5, 6))
    ok(torch.zeros(2, 4, 5, 6))


def test_an_input_written_in_place_is_named_and_inference_mode_is_left_alone() -> None:
    class InPlace(nn.Module):
        def forward(self, x, y):
            y.mul_(2)
            return torch.zeros(x.shape[0], 3, *x.shape[-2:])

    module = attach_guard(InPlace(), ContractGuard("fusion_block", "inplace", "p", FeatureSpec(3), mode="always"))
    with pytest.raises(ContractBroken, match="modified its input in place:\n- input tensor 1 was written during forward"):
        module(torch.zeros(2, 4, 5, 6), torch.ones(2))
    with torch.inference_mode():
        module(torch.zeros(2, 4, 5, 6), torch.ones(2))  # no version counters: nothing to compare


def test_first_nonfinite_names_the_first_plugin_from_a_finite_input() -> None:
    class Stage(nn.Module):
        def __init__(self, poison: bool) -> None:
            super().__init__()
            self.poison = poison

        def forward(self, x):
            return x / 0 if self.poison else x + 1

    first = attach_guard(Stage(False), ContractGuard("fusion_block", "clean", "a", FeatureSpec(4), mode="first"))
    second = attach_guard(Stage(True), ContractGuard("fusion_block", "divider", "b", FeatureSpec(4), mode="first"))
    third = attach_guard(Stage(False), ContractGuard("fusion_block", "after", "c", FeatureSpec(4), mode="first"))
    model = nn.Sequential(first, second, third)
    x = torch.ones(1, 4, 2, 2)
    model(torch.full_like(x, float("inf")))  # each guard checks this case once (no finiteness promised)
    found = first_nonfinite(model, lambda: model(x))
    assert found is not None and found.startswith("plugin divider (fusion_block at b) gave the first non-finite output")
    assert "16 of 16 values are NaN or inf" in found
    assert all(not m._forward_hooks or all(isinstance(h, ContractGuard) for h in m._forward_hooks.values())
               for m in model)  # its watching hooks are removed again
    healthy = nn.Sequential(attach_guard(Stage(False), ContractGuard("fusion_block", "ok", "a", FeatureSpec(4))))
    healthy(x)
    assert first_nonfinite(healthy, lambda: healthy(x)) is None


def test_tracing_is_seen_under_fx_and_jit_and_not_in_eager() -> None:  # torch.compile takes 7 s: see the next test
    from pyfu_registry.graph.guard import tracing

    class Records(nn.Module):
        def __init__(self) -> None:
            super().__init__()
            self.seen: list[bool] = []

        def forward(self, x):
            self.seen.append(tracing())
            return x + 1

    module = Records()
    module(torch.zeros(1, 1, 2, 2))
    torch.fx.symbolic_trace(module)
    torch.jit.trace(module, torch.zeros(1, 1, 2, 2), check_trace=False)
    assert module.seen == [False, True, True]



@pytest.mark.parametrize("compiling, exporting", [(True, False), (False, True)])
def test_compiling_or_exporting_alone_is_tracing(monkeypatch, compiling, exporting) -> None:
    from pyfu_registry.graph.guard import tracing

    monkeypatch.setattr(torch.compiler, "is_compiling", lambda: compiling)  # what torch.compile's frames see
    monkeypatch.setattr(torch.compiler, "is_exporting", lambda: exporting)
    assert tracing()


def test_preflight_runs_one_batch_in_eval_mode_without_gradient_and_restores_the_modes() -> None:
    from pyfu_registry.graph.guard import preflight

    class Whole(nn.Module):
        def __init__(self) -> None:
            super().__init__()
            self.block = nn.Identity()
            self.calls: list[tuple] = []

        def forward(self, range_image, camera_image, mapping):
            self.calls.append((range_image, camera_image, mapping, self.training, self.block.training,
                               torch.is_grad_enabled()))
            return self.block(range_image)

    model = Whole()
    model.block.eval()
    batch = {"range_image": torch.zeros(2, 1, 2, 2), "camera_image": torch.ones(2, 3, 2, 2), "mapping": torch.ones(1)}
    preflight(model, batch)
    (range_image, camera, mapping, training, block_training, grad), = model.calls
    assert range_image is batch["range_image"] and camera is batch["camera_image"] and mapping is batch["mapping"]
    assert (training, block_training, grad) == (False, False, False)
    assert model.training and not model.block.training  # each module's own mode back
    preflight(model, {"range_image": torch.zeros(2, 1, 2, 2)})
    assert model.calls[1][1:3] == (None, None)  # a lidar-only batch

    class Liar(nn.Module):
        def forward(self, range_image, camera_image, mapping):
            return self.inner(range_image)

    liar = Liar()
    liar.inner = attach_guard(Shaped(channels=2), ContractGuard("fusion_block", "liar", "p", FeatureSpec(3)))
    with pytest.raises(ContractBroken, match="plugin liar"):
        preflight(liar, batch)
    assert liar.training and liar.inner.training  # restored after a refusal too


def test_a_list_input_is_checked_against_its_first_level() -> None:
    class Head(nn.Module):
        def forward(self, levels):
            return torch.zeros(levels[0].shape[0], 2, 3, 3)  # the finest level is 4x6: a lie

    guard = ContractGuard("head", "lister", "head", HeadSpec(FeatureSpec(2)))
    module = attach_guard(Head(), guard)
    with pytest.raises(ContractBroken, match=r"for input 4×6, got 2 channels 3×3"):
        module([torch.zeros(2, 5, 4, 6), torch.zeros(2, 7, 2, 3)])
    guard.reference = (2, 2)
    with pytest.raises(ContractBroken, match=r"for input 2×2 \(input 4×6\), got 2 channels 3×3"):
        module([torch.zeros(2, 5, 4, 6), torch.zeros(2, 7, 3, 3)])


def test_a_guard_called_without_its_pre_hook_still_checks_and_mode_off_never_does() -> None:
    guard = ContractGuard("fusion_block", "direct", "p", FeatureSpec(3), mode="always")
    x = torch.zeros(2, 4, 5, 6)
    with pytest.raises(ContractBroken, match="broke its declared output spec"):
        guard(nn.Identity(), (x,), torch.zeros(2, 2, 5, 6))  # registered by hand, no pre-hook ran
    off = ContractGuard("fusion_block", "direct", "p", FeatureSpec(3), mode="off")
    assert off.key((x,)) is None
    assert off(nn.Identity(), (x,), torch.zeros(2, 2, 5, 6)) is None


def test_messages_carry_their_hint_and_one_line_per_problem() -> None:
    guard = ContractGuard("fusion_block", "named", "fusion.levels[1].block", FeatureSpec(3))
    assert guard.message("did a thing", ["first", "second"]) == (
        "plugin named (fusion_block at fusion.levels[1].block) did a thing:\n- first\n- second\n"
        "  hint: its output_spec and its module's forward disagree; `pyfu check-plugin named` shows every "
        "broken promise")

    class InPlace(nn.Module):
        def forward(self, x):
            x.add_(1)
            return torch.zeros(x.shape[0], 3, *x.shape[-2:])

    module = attach_guard(InPlace(), ContractGuard("fusion_block", "inplace", "p", FeatureSpec(3)))
    with pytest.raises(ContractBroken) as broken:
        module(torch.zeros(1, 2, 2, 2))
    assert ("hint: the engine feeds one tensor to several modules, and autograd needs it unchanged: compute "
            "into new tensors (y = x * s, not x.mul_(s));") in str(broken.value)


def test_first_nonfinite_gives_the_hint_and_an_always_guards_refusal() -> None:
    class Divider(nn.Module):
        def forward(self, x):
            return x / 0

    model = nn.Sequential(attach_guard(Divider(), ContractGuard("fusion_block", "divider", "b", FeatureSpec(4))))
    model(torch.full((1, 4, 2, 2), float("inf")))
    found = first_nonfinite(model, lambda: model(torch.ones(1, 4, 2, 2)))
    assert found is not None and ("hint: a division, log or sqrt without an epsilon, or an overflow, in its "
                                  "forward;") in found

    class Liar(nn.Module):
        def forward(self, x):
            return torch.zeros(1, 1, 1, 1)

    always = nn.Sequential(attach_guard(Liar(), ContractGuard("fusion_block", "liar", "c", FeatureSpec(4),
                                                              mode="always")))
    found = first_nonfinite(always, lambda: always(torch.ones(1, 4, 2, 2)))
    assert found is not None and found.startswith("plugin liar (fusion_block at c) broke its declared output spec")


def test_first_nonfinite_passes_over_a_module_called_with_keywords_only() -> None:
    class Keywords(nn.Module):
        def forward(self, x=None):
            return x / 0

    module = attach_guard(Keywords(), ContractGuard("fusion_block", "keywords", "k", FeatureSpec(4)))
    assert first_nonfinite(module, lambda: module(x=torch.ones(1, 4, 2, 2))) is None
