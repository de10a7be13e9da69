"""``dvbench perf vision``: speed of the vision front end on this machine.

Prints, in one run so the figures compare: backbone forward time per frame (batched,
as :func:`davincinet.vision.frame_features` runs it, and batch 1, as the online
predictor does), with and without channels-last memory, and the tracker's time per
frame on synthetic frames and on frames the size of JIGSAWS video. The machine may be
shared; rerun and compare ratios rather than absolute numbers.
"""

from __future__ import annotations

import argparse
import time


def _per_call(fn, repeat: int) -> float:
    fn()  # warm-up: first calls allocate and pick kernels
    t0 = time.perf_counter()
    for _ in range(repeat):
        fn()
    return (time.perf_counter() - t0) / repeat


def backbone_rows(batch: int, repeat: int) -> list[tuple]:
    """``(backbone, input size, batch, ms/frame plain, ms/frame channels-last)`` rows.

    Parameters
    ----------
    batch : int
        Frames per batch (each backbone is also timed at batch 1).
    repeat : int
        Best of this many runs.
    """
    import torch

    from davincinet.vision import BACKBONES, build_backbone

    rows = []
    for name in BACKBONES:
        torch.manual_seed(0)
        model = build_backbone(name, pretrained=name == "efficientnet-lite0")
        S = model.input_size
        for b in (batch, 1):
            x = torch.rand(b, 3, S, S)
            with torch.inference_mode():
                n = repeat if b > 1 else 10 * repeat  # batch 1 is quick: time more calls
                plain = _per_call(lambda: model(x), n) / b
                cl = model.to(memory_format=torch.channels_last)
                xc = x.contiguous(memory_format=torch.channels_last)
                fast = _per_call(lambda: cl(xc), n) / b
                model = model.to(memory_format=torch.contiguous_format)
            rows.append((name, S, b, 1000 * plain, 1000 * fast))
    return rows


def tracker_rows(n_frames: int) -> list[tuple]:
    """Timing rows of the instrument tracker over ``n_frames`` synthetic frames (ms/frame)."""
    import cv2

    from dvbase.data.synthetic import make_synthetic
    from davincinet.vision import InstrumentTracker

    trial = make_synthetic(n_users=1, trials_per_user=1, seed=0, image_size=128)[0]
    frames = [f for _, f in trial.video.read_many(trial.frame_index[:n_frames])]
    rows = []
    for label, size in (("synthetic 128x128", None), ("640x480 (JIGSAWS size)", (640, 480))):
        fr = frames if size is None else [cv2.resize(f, size, interpolation=cv2.INTER_LINEAR) for f in frames]
        live = InstrumentTracker().online(fr[0].shape[:2], rate_hz=10.0)
        t0 = time.perf_counter()
        for f in fr:
            live.step(f)
        rows.append((label, 1000 * (time.perf_counter() - t0) / len(fr)))
    return rows


def main(argv=None) -> int:
    """``dvbench perf vision [options]``: print the timings; returns the exit code."""
    import torch

    p = argparse.ArgumentParser(prog="dvbench perf vision", description=__doc__.split("\n")[0])
    p.add_argument("--batch", type=int, default=32)
    p.add_argument("--repeat", type=int, default=3)
    p.add_argument("--frames", type=int, default=200, help="frames for the tracker timing")
    p.add_argument("--threads", type=int, default=None, help="torch threads (default: torch's)")
    args = p.parse_args(argv)
    if args.threads:
        torch.set_num_threads(args.threads)
    print(f"torch {torch.__version__}, {torch.get_num_threads()} threads (the machine may be shared)\n")
    print("| backbone | input | batch | ms/frame | ms/frame channels-last | speed-up |")
    print("| --- | --- | --- | --- | --- | --- |")
    for name, S, b, plain, fast in backbone_rows(args.batch, args.repeat):
        print(f"| {name} | {S} | {b} | {plain:.1f} | {fast:.1f} | {plain / fast:.2f}x |", flush=True)
    print("\n| tracker input | ms/frame |")
    print("| --- | --- |")
    for label, ms in tracker_rows(args.frames):
        print(f"| {label} | {ms:.2f} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
