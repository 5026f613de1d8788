"""Probes that say why a trained policy fails where its training error says it should not.

    python -m eval.probe steer --checkpoint CKPT --task ReachTarget [--scenes 12] [--split seen]
    python -m eval.probe paths --checkpoint CKPT --dataset runs/X/data/ReachTarget-v1 [--samples 24]
    python -m eval.probe attributes --dataset runs/X/data/ReachTarget-v1 [--encoder effnet-lite0]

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

``heldout`` (:func:`heldout`, no command of its own: ``eval.curve`` calls it at every budget): the
trainer's batch metrics on every sample of a dataset the policy never trained on, no augmentation;
beside the training batches' error, it tells learning the task from learning the training scenes.

``attributes``: can a policy tell the target's attribute (its colour, its shape) from what it is
given? Per sample, the frozen encoder's dense features lifted to the target's points (those within
``--radius`` of the grounding position, as the semantic branch lifts them) and, beside them, the
points' mean RGB; a linear classifier of the target attribute for each, trained on the first
three quarters of the episodes and scored on the rest. Features that cannot name the colour of
the ball they sit on cannot ground "the red ball" in a new scene, however well a policy fits.
No checkpoint: it probes the inputs, not a policy.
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


def _evaluation_samples(policy, dataset: Path):
    """(the policy's config on ``dataset``, its samples as training builds them without augmentation):
    the trainer's caches of ``dataset`` (made when missing, with the policy's frozen encoder)."""
    from sgr.data.caches import ensure_caches
    from sgr.data.dataset import SGRDataset
    from sgr.nn.encoders import build_encoder
    from sgr.policies import get_method

    cfg = replace(policy.cfg, data=replace(policy.cfg.data, datasets=(str(dataset),)))
    spec = get_method(cfg.model.method)
    enc = cfg.model.encoder
    caches = ensure_caches(
        cfg.data.datasets, cfg, spec, lambda: build_encoder(enc.name, enc.image_size, enc.clip_weights), build=True
    )
    return cfg, SGRDataset(cfg.data.datasets, caches, cfg, spec, training=False)


def heldout(policy, dataset: Path, batch_size: int = 8) -> dict:
    """The trainer's batch metrics on every sample of ``dataset`` (demos the policy was not trained on),
    the policy in eval mode and no augmentation: mean translation error (m), rotation-bin accuracy and
    loss, as ``metrics.jsonl`` logs them for training batches. A training error far below this one is a
    policy that learned its training scenes, not the task.

    Returns:
        ``{"samples": S, "trans_err_m": .., "rot_acc": .., "loss": ..}`` (means over the S samples).
    """
    import torch

    from sgr.data.dataset import collate

    _, data = _evaluation_samples(policy, dataset)
    if len(data) == 0:
        raise ValueError(f"{dataset}: no samples to score")
    was_training = policy.training
    policy.eval()
    sums: dict[str, float] = {}
    try:
        with torch.no_grad():
            for start in range(0, len(data), batch_size):
                idx = range(start, min(start + batch_size, len(data)))
                _, logs = policy(collate([data[(i, 0)] for i in idx]))
                for k in ("trans_err_m", "rot_acc", "loss"):
                    sums[k] = sums.get(k, 0.0) + logs[k] * len(idx)
    finally:
        policy.train(was_training)
    return {"samples": len(data), **{k: round(v / len(data), 6) for k, v in sums.items()}}


def paths(policy, dataset: Path, samples: int) -> dict:
    """Median distance (m) of each path's prediction to the samples' actions, and between the paths."""
    import h5py
    import numpy as np
    import torch

    from sgr.data import keys
    from sgr.data.dataset import collate
    from sgr.data.files import read_strings

    cfg, data = _evaluation_samples(policy, dataset)
    idx = list(range(0, len(data), max(1, len(data) // samples)))[:samples]
    batch = collate([data[(i, 0)] for i in idx])
    policy.eval()
    with torch.no_grad():
        trained = policy.head_outputs(policy.encode_amp(batch))["trans"].cpu().numpy()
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


def attributes(
    dataset: Path,
    encoder: str = "effnet-lite0",
    radius: float = 0.04,
    steps: int = 500,
    encoder_size: int | None = None,
) -> dict:
    """Held-out accuracy of a linear probe of the target attribute from the lifted frozen features
    at the target's points, and from their mean RGB; ``encoder_size``: the encoder's input side
    (``sgr.train --encoder-size``, default 256). Returns ``{"samples", "classes", "chance",
    "held_out", "features": {"train", "held_out"}, "rgb": {...}, "points_median"}``."""
    import h5py
    import numpy as np
    import torch
    import torch.nn.functional as F

    from sgr.data import keys
    from sgr.data.caches import ensure_caches
    from sgr.data.dataset import SGRDataset
    from sgr.data.files import DatasetError, dataset_info, read_strings
    from sgr.nn.encoders import build_encoder
    from sgr.nn.semantic import bilinear_lift
    from sgr.policies import get_method
    from sgr.train_args import TrainArgs, config_from_args

    # the trainer's configuration of an ``sgr`` run on this dataset: its cameras, points and caches
    cfg = config_from_args(TrainArgs(dataset=(str(dataset),), out="", encoder=encoder, encoder_size=encoder_size))
    image_hw = tuple(dataset_info(dataset).camera_size)
    spec = get_method("sgr")
    with h5py.File(dataset / keys.SAMPLES_FILE, "r") as f:
        names = read_strings(f[keys.TARGET_ATTRIBUTE]) if keys.TARGET_ATTRIBUTE in f else []
        episodes = f[keys.EPISODE_ID][:]
    classes = sorted(set(names) - {""})
    if len(classes) < 2:
        raise DatasetError(
            f"{dataset} names fewer than two target attributes: a generalization task's dataset is needed"
        )
    e = cfg.model.encoder
    caches = ensure_caches(cfg.data.datasets, cfg, spec, lambda: build_encoder(e.name, e.image_size, e.clip_weights))
    data = SGRDataset(cfg.data.datasets, caches, cfg, spec, training=False)
    feats, rgbs, counts = [], [], []
    for i in range(len(data)):
        s = data[(i, 0)]
        near = (s[keys.B_POINTS] - s[keys.B_GROUND_POS]).norm(dim=-1) < radius  # (M,)
        counts.append(int(near.sum()))
        pix = s[keys.B_PIXELS][near]
        lifted = bilinear_lift(s[keys.B_IMAGE_FEATS][None].float(), pix[None], image_hw)[0]
        feats.append(lifted.mean(1) if len(pix) else torch.zeros(lifted.shape[0]))
        rgbs.append(s[keys.B_COLORS][near].mean(0) if len(pix) else torch.zeros(3))
    y = torch.tensor([classes.index(n) if n in classes else -1 for n in names])
    order = sorted(set(episodes.tolist()))
    train = torch.from_numpy(np.isin(episodes, order[: max(1, int(0.75 * len(order)))])) & (y >= 0)
    test = ~train & (y >= 0)
    if not test.any():
        raise DatasetError(f"{dataset}: too few episodes to hold a quarter out")

    def probe(x: torch.Tensor) -> dict:
        x = (x - x[train].mean(0)) / (x[train].std(0) + 1e-6)
        torch.manual_seed(0)
        lin = torch.nn.Linear(x.shape[1], len(classes))
        opt = torch.optim.Adam(lin.parameters(), 1e-2, weight_decay=1e-3)
        for _ in range(steps):
            opt.zero_grad()
            F.cross_entropy(lin(x[train]), y[train]).backward()
            opt.step()
        with torch.no_grad():
            hit = lin(x).argmax(-1) == y
        return {
            "train": round(float(hit[train].float().mean()), 3),
            "held_out": round(float(hit[test].float().mean()), 3),
        }

    return {
        "samples": len(names),
        "classes": classes,
        "chance": round(1 / len(classes), 3),
        "held_out": int(test.sum()),
        "points_median": float(np.median(counts)),
        "feature_hw": list(s[keys.B_IMAGE_FEATS].shape[-2:]),
        "features": probe(torch.stack(feats)),
        "rgb": probe(torch.stack(rgbs)),
    }


def main(argv=None) -> int:
    from sgr.train_args import add_train_options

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
    a = sub.add_parser("attributes", help="do the frozen features tell the target's attribute")
    a.add_argument("--dataset", required=True)
    a.add_argument("--encoder", default="effnet-lite0")
    a.add_argument("--radius", type=float, default=0.04, help="metres around the grounding position")
    add_train_options(a, "encoder-size")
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
        if args.probe == "attributes":
            from sgr.nn.encoders import encoder_names

            if args.encoder not in encoder_names():
                raise ValueError(f"unknown --encoder {args.encoder!r}; choose from {encoder_names()}")
            if not args.radius > 0:
                raise ValueError(f"--radius must be > 0 metres, got {args.radius}")
            out = attributes(Path(args.dataset), args.encoder, args.radius, encoder_size=args.encoder_size)
            print(
                f"{args.dataset}: the target's attribute ({len(out['classes'])} classes, chance {out['chance']}) "
                f"from {args.encoder}'s features ({out['feature_hw'][0]} x {out['feature_hw'][1]}) at its points: "
                f"{out['features']['held_out']:.3f} held out "
                f"({out['held_out']} samples; {out['features']['train']:.3f} train); from their mean RGB: "
                f"{out['rgb']['held_out']:.3f} ({out['rgb']['train']:.3f}); {json.dumps(out)}"
            )
            return 0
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
