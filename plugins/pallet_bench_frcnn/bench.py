"""Accuracy and speed of the frcnn detector on one dataset, in one process, one thread:

    python -m pallet_bench_frcnn.bench --dataset 'pdt:../shared/datasets/pdt#test'

For each configuration: detection/classification/localisation figures with the
project's metric definitions (`pallet_bench.evaluation.detection`: Hungarian matching of
face centres within 0.3 m per frame) and the median time per stage (bitmap, networks,
pose) per frame. Then a speed run: each configuration (and with --variants, variants of
`fast` that undo one design choice each) and torchvision's stock
`fasterrcnn_mobilenet_v3_large_320_fpn` (untrained, eval mode, min_size = max_size =
250, on the 250 x 250 bitmap of the same scans) timed round-robin frame by frame, so
the load of a shared machine hits all alike; ratios against the stock model. Prints
JSON (and writes it with --json)."""
from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time

import numpy as np


def _ms(values) -> float:
    return round(float(np.median(values)) * 1000, 3)


def evaluate(detector, sequences, threshold: float) -> dict:
    from pallet_bench.evaluation.detection import evaluate_detection, frame_data, hidden_faces
    from pallet_bench.evaluation.runner import frame_truth

    frames, stages = [], {"bitmap": [], "networks": [], "pose": [], "fine": [], "total": []}
    for seq in sequences:
        for t, scan in enumerate(seq.scans):
            t0 = time.perf_counter()
            dets, st = detector.detect_timed(scan)
            stages["total"].append(time.perf_counter() - t0)
            for k, v in st.items():
                stages[k].append(v)
            truth, _, has = frame_truth(seq, t)      # the run's definitions, "don't care" included
            hidden = hidden_faces(seq.truth, t) if truth is not None else None
            frames.append(frame_data(seq.name, t, dets, truth, hidden, has))
    ev = evaluate_detection(frames, threshold)
    return {"detection": ev.detection, "classification": ev.classification, "localisation": ev.localisation,
            "timing_ms_median": {k: _ms(v) for k, v in stages.items()}, "frames": len(frames)}


def reference_model():
    """torchvision's stock detector, untrained, at the bitmap's size: the yardstick."""
    from torchvision.models.detection import fasterrcnn_mobilenet_v3_large_320_fpn

    return fasterrcnn_mobilenet_v3_large_320_fpn(weights=None, weights_backbone=None,
                                                 min_size=250, max_size=250).eval()


def reference_detect(model, scan):
    import torch

    from pallet_bench.raster import PDT_GRID

    with torch.inference_mode():
        img = torch.from_numpy(PDT_GRID.render(scan, 1, np.float32))[None].expand(3, -1, -1)
        return model([img])


def variants(det) -> dict:
    """Variants of a loaded `fast` detector, each one change, to measure what each buys."""
    import copy

    import torch
    from torchvision.models.detection.anchor_utils import AnchorGenerator
    from torchvision.models.detection.transform import GeneralizedRCNNTransform

    def clone():
        d = copy.copy(det)
        d.region, d.classifier = copy.deepcopy(det.region), copy.deepcopy(det.classifier)
        return d

    out = {}
    d = clone()
    d.region.transform.resize = GeneralizedRCNNTransform.resize.__get__(d.region.transform)
    out["with torchvision resize"] = d
    d = clone()
    d.region.rpn.anchor_generator.forward = AnchorGenerator.forward.__get__(d.region.rpn.anchor_generator)
    out["anchors recomputed per frame"] = d
    d = clone()
    d.region.rpn._pre_nms_top_n["testing"], d.region.rpn._post_nms_top_n["testing"] = 1000, 1000
    out["1000 proposals (torchvision default)"] = d
    d = clone()
    d.classifier = torch.ao.quantization.quantize_dynamic(d.classifier, {torch.nn.Linear}, dtype=torch.qint8)
    d.region.roi_heads.box_head = torch.ao.quantization.quantize_dynamic(
        d.region.roi_heads.box_head, {torch.nn.Linear}, dtype=torch.qint8)
    out["int8 dynamic quantisation of the FC layers"] = d
    d = clone()
    g = det.grid
    with torch.inference_mode():
        ex = torch.zeros(1, 1, g.height, g.width)
        d.region.backbone = torch.jit.freeze(torch.jit.trace(d.region.backbone.eval(), ex))
        d.region.backbone.out_channels = det.region.backbone.out_channels
        d.classifier = torch.jit.freeze(torch.jit.trace(d.classifier.eval(), torch.zeros(3, 1, det.arch.crop, det.arch.crop)))
    out["TorchScript (traced, frozen) backbone + classifier"] = d
    return out


def interleaved_ms(callables: dict, scans, warmup: int = 3) -> dict:
    """Median ms per frame of each callable, timed round-robin frame by frame so that the
    load of a shared machine hits all of them alike."""
    times = {k: [] for k in callables}
    for i, scan in enumerate(scans):
        for k, f in callables.items():
            t0 = time.perf_counter()
            f(scan)
            if i >= warmup:
                times[k].append(time.perf_counter() - t0)
    return {k: _ms(v) for k, v in times.items()}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m pallet_bench_frcnn.bench", description=__doc__.split("\n\n")[0])
    p.add_argument("--dataset", default="pdt:../shared/datasets/pdt#test")
    p.add_argument("--configs", default="fast,paper", help="comma-separated: fast, paper")
    p.add_argument("--set", dest="settings", action="append", default=[], metavar="KEY=VALUE",
                   help="detector settings, e.g. weights=W.pt (applies to every config)")
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--timing-frames", type=int, default=60, help="frames of the interleaved speed run")
    p.add_argument("--no-reference", action="store_true", help="skip the stock torchvision model")
    p.add_argument("--variants", action="store_true", help="also time variants of `fast` (what each choice buys)")
    p.add_argument("--json", metavar="FILE")
    args = p.parse_args(argv)

    import torch

    from pallet_bench.errors import UserError
    from pallet_bench.plugins import registry
    from pallet_bench.sources import open_dataset

    torch.set_num_threads(args.threads)
    try:
        sequences = list(open_dataset(args.dataset).sequences())
        spec = registry().get("frcnn")
        out = {"dataset": args.dataset, "threads": args.threads, "torch": torch.__version__,
               "machine": {"cpu": platform.processor() or platform.machine(), "cores": os.cpu_count(),
                           "python": platform.python_version()}, "configs": {}}
        for name in [c.strip() for c in args.configs.split(",") if c.strip()]:
            det = spec.make({**dict(s.split("=", 1) for s in args.settings), "config": name})
            res = evaluate(det, sequences, spec.default_threshold)
            res["weights_sha256"] = det.weights_sha256
            out["configs"][name] = res
            print(f"{name}: AP {res['detection']['ap']}, accuracy {res['classification']['accuracy']}, "
                  f"ms per stage {json.dumps(res['timing_ms_median'])}", file=sys.stderr)
        scans = [sc for seq in sequences for sc in seq.scans][:args.timing_frames]
        dets = {name: spec.make({**dict(s.split("=", 1) for s in args.settings), "config": name})
                for name in out["configs"]}
        calls = {name: d.detect for name, d in dets.items()}
        if not args.no_reference:
            ref = reference_model()
            calls["reference"] = lambda scan: reference_detect(ref, scan)
        if args.variants and "fast" in dets:
            calls.update({f"fast: {k}": v.detect for k, v in variants(dets["fast"]).items()})
        speed = interleaved_ms(calls, scans)
        out["speed_ms_median"] = speed
        out["timing_frames"] = len(scans)
        if "reference" in speed:
            out["speedup_vs_reference"] = {k: round(speed["reference"] / v, 2) for k, v in speed.items() if k != "reference"}
    except UserError as exc:
        print(f"bench: error: {exc}", file=sys.stderr)
        return 2
    print(json.dumps(out, indent=2))
    if args.json:
        from pallet_bench.commands.common import write_json

        write_json(args.json, out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
