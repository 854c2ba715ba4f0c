"""Benchmark of the obstacle world at the default params: frames rendered per second, classifier
training and inference images per second (prints figures; nothing is asserted).

    python -m benchmarks.obstacles [--frames 400]
"""
from __future__ import annotations

import argparse
import os
import time

os.environ.setdefault("MUJOCO_GL", "egl")

import torch  # noqa: E402

from stages.params import ObstacleTrainParams, ObstacleWorldParams, load_params  # noqa: E402
from stages.simulate import frames as frames_mod  # noqa: E402
from stages.simulate.camera import SceneRenderer  # noqa: E402
from stages.train.classifier import build_model, infer_with_activations  # noqa: E402


def bench_render(params: ObstacleWorldParams, n: int) -> None:
    layout, paths = frames_mod.build_world("train", params)
    poses = [(p.x[s], p.y[s], p.yaw[s]) for p in paths for s in range(params.steps_per_path)][:n]
    with SceneRenderer(layout, "day", params) as scene:
        scene.place(*poses[0])
        scene.render()
        tic = time.perf_counter()
        for pose in poses:
            scene.place(*pose)
            scene.render()
        render_fps = len(poses) / (time.perf_counter() - tic)
    by_prop: dict = {}
    for p in paths:
        by_prop.setdefault(p.property, []).append(p)
    group = by_prop["rain"][: max(1, n // params.steps_per_path)]
    tic = time.perf_counter()
    table = frames_mod.render_group(layout, group, "rain", params, 0)
    full_fps = table.num_rows / (time.perf_counter() - tic)
    print(f"render only ({params.image_size} px, day):            {render_fps:8.1f} frames/s")
    print(f"full frame (render+rain+LiDAR+labels+PNG, new renderer): {full_fps:8.1f} frames/s")


def bench_cnn(params: ObstacleTrainParams, size: int) -> None:
    torch.set_num_threads(params.threads)
    torch.manual_seed(0)
    model = build_model(size, params)
    opt = torch.optim.Adam(model.parameters(), lr=params.lr)
    x = torch.randint(0, 256, (params.batch_size, 3, size, size), dtype=torch.uint8)
    y = torch.randint(0, 2, (params.batch_size,))
    steps = 8
    for i in range(steps + 1):
        if i == 1:
            tic = time.perf_counter()
        loss = torch.nn.functional.cross_entropy(model(x), y)
        opt.zero_grad()
        loss.backward()
        opt.step()
    train_ips = steps * params.batch_size / (time.perf_counter() - tic)
    xs = torch.randint(0, 256, (4 * params.eval_batch_size, 3, size, size), dtype=torch.uint8)
    infer_with_activations(model, xs[: params.eval_batch_size], params.eval_batch_size)
    tic = time.perf_counter()
    infer_with_activations(model, xs, params.eval_batch_size)
    infer_ips = len(xs) / (time.perf_counter() - tic)
    print(f"classifier training ({size} px, batch {params.batch_size}, {params.threads} threads): "
          f"{train_ips:8.1f} images/s")
    print(f"classifier inference + 4096 activations (batch {params.eval_batch_size}): {infer_ips:8.1f} images/s")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=400, help="frames to render")
    args = ap.parse_args()
    world = load_params(ObstacleWorldParams, "simulate.obstacles")
    train = load_params(ObstacleTrainParams, "train.obstacles")
    print(f"torch {torch.__version__}, {torch.get_num_threads()} threads; cores: {os.cpu_count()}")
    bench_render(world, args.frames)
    bench_cnn(train, world.image_size)


if __name__ == "__main__":
    main()
