"""Probes that say why a trained policy fails where its training error says it should not.

    python -m eval.probe steer --checkpoint CKPT --task ReachTarget [--scenes 12] [--split seen]
    python -m eval.probe paths --checkpoint CKPT --dataset runs/X/data/ReachTarget-v1 [--samples 24]

``steer``: does the instruction steer the policy? In each new scene (the final episodes' seeds) the
policy's first keyframe is asked for once per name of the split's vocabulary ("reach the red ball",
"reach the blue ball", ...); each keyframe is matched to the scene's object it reaches (within
:data:`eval.protocol.records.WRONG_OBJECT_TOLERANCE_M`, else none). A policy that reads the
instruction reaches as many objects as the scene has; a language-blind one reaches the same object
whatever it is told. The reach tasks only (they say where their objects are).

``paths``: does the rollout see what training saw? On dataset samples, the position the training
path predicts (the batch the trainer builds, its caches, no augmentation) against the one the
rollout path predicts from the raw views (``predict_action``): apart, the observation path is
broken; together but far from the new scenes' targets, the policy learned its training scenes.
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import replace
from pathlib import Path

from sgr.utils.interrupt import command


def _vocabulary(env_id: str, split: str) -> list[str]:
    from maniskill_tasks.attributes import SEEN_COLORS, SEEN_SHAPES, UNSEEN_COLORS, UNSEEN_SHAPES

    names = {
        "ReachTarget-v1": {"seen": SEEN_COLORS, "unseen": UNSEEN_COLORS},
        "ReachShape-v1": {"seen": SEEN_SHAPES, "unseen": UNSEEN_SHAPES},
    }
    if env_id not in names:
        raise ValueError(f"steer probes the reach tasks (ReachTarget, ReachShape), not {env_id}")
    return list(names[env_id][split])


def steer(policy, env_id: str, scenes: int, split: str = "seen", first_seed: int = 2_000_000, evaluator=None) -> dict:
    """Per scene: the object each instruction's first keyframe reaches (0 the instructed one, k > 0
    the k-th other, -1 none). Returns ``{"scenes": [...], "distinct": {n: count}, "instructed": n}``:
    how many scenes saw n distinct objects reached, and in how many the real instruction reached
    the instructed object."""
    import numpy as np

    from eval.protocol.records import WRONG_OBJECT_TOLERANCE_M
    from eval.rollout import Evaluator

    vocab = _vocabulary(env_id, split)
    ev = evaluator or Evaluator(env_id, split)
    rows: list[dict] = []

    class Probe:
        def predict_action(self, obs):
            u = ev.env.unwrapped
            target = getattr(u, "target_hover_point", u.instructed_position)()[0]
            objects = np.concatenate([target[None].cpu().numpy(), u.distractor_positions()[0].cpu().numpy()])
            template = type(u).INSTRUCTION_TEMPLATES[0]

            def reached(instruction: str) -> int:
                pos = np.asarray(policy.predict_action({**obs, "instruction": instruction}).pos, np.float64)
                d = np.linalg.norm(objects - pos, axis=1)
                return int(d.argmin()) if d.min() <= WRONG_OBJECT_TOLERANCE_M else -1

            rows.append(
                {
                    "instructed": reached(obs["instruction"]),
                    "by_name": {n: reached(template.format(n)) for n in vocab},
                }
            )
            raise _Done

    try:
        for seed in range(first_seed, first_seed + scenes):
            ev.run(Probe(), seed)
    finally:
        if evaluator is None:
            ev.close()
    distinct: dict[str, int] = {}
    for r in rows:
        n = str(len({k for k in r["by_name"].values() if k >= 0}))
        distinct[n] = distinct.get(n, 0) + 1
    return {
        "env_id": env_id,
        "split": split,
        "scenes": rows,
        "distinct": dict(sorted(distinct.items())),
        "instructed": sum(r["instructed"] == 0 for r in rows),
    }


class _Done(RuntimeError):
    """Ends a probed episode after its first observation (the rollout counts it a policy failure)."""


def paths(policy, dataset: Path, samples: int) -> dict:
    """Median distance (m) of each path's prediction to the samples' actions, and between the paths."""
    import h5py
    import numpy as np
    import torch

    from sgr.data import keys
    from sgr.data.caches import ensure_caches
    from sgr.data.dataset import SGRDataset, collate
    from sgr.data.files import read_strings
    from sgr.nn.encoders import build_encoder
    from sgr.policies import get_method

    cfg = replace(policy.cfg, data=replace(policy.cfg.data, datasets=(str(dataset),)))
    spec = get_method(cfg.model.method)
    enc = cfg.model.encoder
    caches = ensure_caches(
        cfg.data.datasets, cfg, spec, lambda: build_encoder(enc.name, enc.image_size, enc.clip_weights), build=True
    )
    data = SGRDataset(cfg.data.datasets, caches, cfg, spec, training=False)
    idx = list(range(0, len(data), max(1, len(data) // samples)))[:samples]
    batch = collate([data[(i, 0)] for i in idx])
    policy.eval()
    with torch.no_grad():
        trained = policy.head_outputs(policy.encode(batch))["trans"].cpu().numpy()
    truth = batch[keys.B_ACT_POS].numpy()
    rolled = []
    with h5py.File(dataset / keys.SAMPLES_FILE, "r") as f:
        instructions = read_strings(f[keys.INSTRUCTION])
        for i in idx:
            obs = {keys.obs_key(c, k): f[keys.obs_key(c, k)][i] for c in cfg.data.cameras for k in keys.CAMERA_FIELDS}
            obs[keys.PROPRIO] = f[keys.PROPRIO][i]
            obs[keys.INSTRUCTION] = instructions[i]
            rolled.append(np.asarray(policy.predict_action(obs).pos, np.float64))
    rolled = np.stack(rolled)

    def med(a, b) -> float:
        return round(float(np.median(np.linalg.norm(a - b, axis=1))), 4)

    return {
        "samples": len(idx),
        "training_path_error_m": med(trained, truth),
        "rollout_path_error_m": med(rolled, truth),
        "paths_apart_m": med(rolled, trained),
    }


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m eval.probe", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="probe", required=True)
    s = sub.add_parser("steer", help="does the instruction steer the policy")
    s.add_argument("--checkpoint", required=True)
    s.add_argument("--task", required=True)
    s.add_argument("--scenes", type=int, default=12)
    s.add_argument("--split", choices=("seen", "unseen"), default="seen")
    p = sub.add_parser("paths", help="do the training and rollout paths agree")
    p.add_argument("--checkpoint", required=True)
    p.add_argument("--dataset", required=True)
    p.add_argument("--samples", type=int, default=24)
    args = parser.parse_args(argv)
    import maniskill_tasks
    from sgr.checkpoint import CheckpointError, load_policy
    from sgr.data.files import DatasetError

    try:
        if getattr(args, "scenes", 1) < 1 or getattr(args, "samples", 1) < 1:
            raise ValueError("--scenes and --samples must be at least 1")
        if args.probe == "steer":
            env_id = maniskill_tasks.resolve_task(args.task)
            _vocabulary(env_id, args.split)
        else:
            from sgr.data.files import check_dataset_dir

            check_dataset_dir(args.dataset)
        policy = load_policy(args.checkpoint)
    except (ValueError, CheckpointError, DatasetError) as e:
        print(f"eval.probe: {e}", file=sys.stderr)
        return 2
    if args.probe == "steer":
        out = steer(policy, env_id, args.scenes, args.split)
        print(
            f"{args.checkpoint}: over {args.scenes} {args.split} scenes, naming each of "
            f"{len(out['scenes'][0]['by_name'])} names in turn reached this many distinct objects: "
            f"{out['distinct']} (scenes); the real instruction reached the instructed object in "
            f"{out['instructed']}/{args.scenes}"
        )
    else:
        out = paths(policy, Path(args.dataset), args.samples)
        print(f"{args.checkpoint}: {json.dumps(out)}")
    return 0


cli = command(main, "eval.probe")

if __name__ == "__main__":
    cli()
