"""The README's `Use a checkpoint` example runs as written, beside a checkpoint at the path it names."""

import re
from pathlib import Path

import torch
from sgr_testutils import small_cfg

README = Path(__file__).resolve().parents[2] / "README.md"


def _use_block() -> str:
    text = README.read_text()
    start = text.index("**Use** a checkpoint")
    blocks = re.findall(r"```python\n(.*?)```", text[start:], re.S)
    assert blocks, "no python block after **Use** a checkpoint"
    return blocks[0]


def test_readme_use_a_checkpoint_runs_as_written(tmp_path, monkeypatch, capsys):
    from sgr.checkpoint import save_checkpoint
    from sgr.nn.encoders import build_encoder
    from sgr.policies import build_policy

    code = _use_block()
    path = re.search(r'load_policy\("([^"]+)"\)', code).group(1)
    cfg = small_cfg()
    cfg.data.camera_size = (64, 64)
    cfg.model.encoder_fingerprint = build_encoder("random", 64).fingerprint()
    policy = build_policy(cfg)
    opt = torch.optim.AdamW(policy.trainable_parameters())
    sched = torch.optim.lr_scheduler.LambdaLR(opt, lambda s: 1.0)
    run = tmp_path / Path(path).parents[1]
    written = save_checkpoint(run, int(Path(path).stem.split("_")[1]), cfg, policy, opt, sched)
    assert written == tmp_path / path
    monkeypatch.chdir(tmp_path)
    exec(compile(code, str(README), "exec"), {"__name__": "readme"})
    out = capsys.readouterr().out
    pos, quat, rest = re.fullmatch(r"\[([^\]]*)\] \[([^\]]*)\] (.*)\n", out).groups()
    pos, quat = [float(v) for v in pos.split()], [float(v) for v in quat.split()]
    lo, hi = cfg.model.bounds[:3], cfg.model.bounds[3:]
    assert len(pos) == 3 and all(a <= p <= b for a, p, b in zip(lo, pos, hi)), out
    assert (
        len(quat) == 4
        and abs(sum(q * q for q in quat) - 1) < 1e-4
        and rest.split() in (["0", "0"], ["0", "1"], ["1", "0"], ["1", "1"])
    )
