"""``--compile``: the compiled encoder's step equals the eager one to float tolerance (every method, slow:
each compiles for tens of seconds), and a machine that cannot compile runs eagerly after one line."""

import pytest
import torch
from sgr_testutils import small_cfg

from sgr.config import RunConfig
from sgr.data.synthetic import synthetic_batch
from sgr.nn.compiled import compile_encoder
from sgr.policies import build_policy, get_method, method_names

TRAINABLE = [m for m in method_names() if not get_method(m).weights]


def _policy_and_batch(method):
    cfg = small_cfg()
    cfg.model.set_method(method, cfg.train.preset)
    cfg.model.language = True
    cfg = RunConfig.from_dict(cfg.to_dict())
    torch.manual_seed(0)
    return build_policy(cfg).train(), synthetic_batch(cfg, get_method(method), 2, seed=1, image_hw=(64, 64))


def _step(pol, batch):
    torch.manual_seed(1)
    for p in pol.parameters():
        p.grad = None
    loss, _ = pol(batch)
    loss.backward()
    return float(loss.detach()), {n: p.grad.clone() for n, p in pol.named_parameters() if p.grad is not None}


def test_a_machine_that_cannot_compile_runs_eagerly_after_one_line(monkeypatch, capsys):
    pol, batch = _policy_and_batch("pointnext-lfs")
    state = {k: v.clone() for k, v in pol.checkpoint_state().items()}
    eager_loss, eager_grads = _step(pol, batch)
    pol.load_checkpoint_state(state)

    def no_compiler(fn, **kw):
        def compiled(*a, **k):
            raise OSError("gcc: not found")

        return compiled

    monkeypatch.setattr(torch, "compile", no_compiler)
    assert compile_encoder(pol, "sgr.train")
    loss, grads = _step(pol, batch)
    assert loss == eager_loss and all(torch.equal(grads[n], g) for n, g in eager_grads.items())
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "torch.compile failed on this machine (OSError: gcc: not found)" in err[0], err
    _step(pol, batch)  # said once
    assert capsys.readouterr().err == ""


def test_compile_is_a_flag_that_may_change_on_resume(synth_ds, tmp_path):
    from sgr.train_args import TrainArgs, config_from_args, identity_difference

    a = TrainArgs(dataset=(str(synth_ds),), out=str(tmp_path), preset="smoke", compile=True)
    on, off = config_from_args(a), config_from_args(TrainArgs(dataset=(str(synth_ds),), out="x", preset="smoke"))
    assert on.train.compile and not off.train.compile
    assert identity_difference(on, off) == []


@pytest.mark.slow
@pytest.mark.parametrize("method", TRAINABLE)
def test_the_compiled_step_matches_the_eager_step(method):
    pol, batch = _policy_and_batch(method)
    state = {k: v.clone() for k, v in pol.checkpoint_state().items()}
    eager_loss, eager_grads = _step(pol, batch)
    pol.load_checkpoint_state(state)
    torch._dynamo.reset()
    assert compile_encoder(pol, "test")
    loss, grads = _step(pol, batch)
    assert pol.compiled["compiled"], "it fell back to eager"
    assert abs(loss - eager_loss) <= 1e-4 * abs(eager_loss) + 1e-5
    # float rounding: inductor fuses and reorders sums, and BatchNorm over 2 samples amplifies it; a
    # parameter whose gradient is zero in exact arithmetic (a bias under a softmax) shows pure noise,
    # so each difference is measured against the whole gradient's norm
    total = float(torch.cat([g.flatten() for g in eager_grads.values()]).norm())
    for n, g in eager_grads.items():
        assert float((grads[n] - g).norm()) <= 1e-3 * total, n
