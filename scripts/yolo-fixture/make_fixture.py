#!/usr/bin/env python3
"""Build the YOLOv8-seg parity fixture for the Rust decoder (stages/segment/tests/fixtures/yolo/).

Steps (all CPU, seeded):
  1. draw a small synthetic "warehouse boxes" segmentation dataset (2 classes: kraft, white) with PIL/numpy,
  2. train a reduced YOLOv8-seg (depth 0.33, width 0.125) from scratch with ultralytics,
  3. export it twice to ONNX at a rectangular imgsz: model_raw.onnx (nms=False) and model_nms.onnx (nms=True),
  4. draw a held-out test image whose size and aspect ratio differ from imgsz (so the letterbox pads),
  5. run ultralytics' own predictor on each ONNX file and write expected_raw.json / expected_nms.json.

Training data, runs/ and checkpoints go to --work (outside the repository); only the fixture files go to --out.

Usage (see README.md next to this file):
  YOLO_OFFLINE=1 YOLO_AUTOINSTALL=0 python make_fixture.py --work ../yolo-work \
      --out stages/segment/tests/fixtures/yolo
"""

from __future__ import annotations

import argparse
import json
import os
import random
import shutil
import sys
import time
from pathlib import Path

# Must be set before ultralytics is imported.
os.environ.setdefault("YOLO_OFFLINE", "1")
os.environ.setdefault("YOLO_AUTOINSTALL", "0")

import numpy as np
from PIL import Image, ImageDraw, ImageFilter

NAMES = {0: "kraft", 1: "white"}
IMGSZ = [192, 256]  # export / predict size, (height, width), both multiples of 32
TRAIN_IMGSZ = 256  # ultralytics trains on square batches
TEST_SIZE = (300, 200)  # (width, height) of the held-out image: aspect 3:2 vs imgsz 4:3 -> vertical padding
IOU = 0.7

MODEL_YAML = """\
# Reduced YOLOv8-seg for a test fixture: ultralytics' cfg/models/v8/yolov8-seg.yaml (8.4.x) with
# depth_multiple 0.33 and width_multiple 0.125 instead of the 'n' scale (0.33, 0.25).
nc: 2
depth_multiple: 0.33
width_multiple: 0.125
max_channels: 1024

backbone:
  - [-1, 1, Conv, [64, 3, 2]] # 0-P1/2
  - [-1, 1, Conv, [128, 3, 2]] # 1-P2/4
  - [-1, 3, C2f, [128, True]]
  - [-1, 1, Conv, [256, 3, 2]] # 3-P3/8
  - [-1, 6, C2f, [256, True]]
  - [-1, 1, Conv, [512, 3, 2]] # 5-P4/16
  - [-1, 6, C2f, [512, True]]
  - [-1, 1, Conv, [1024, 3, 2]] # 7-P5/32
  - [-1, 3, C2f, [1024, True]]
  - [-1, 1, SPPF, [1024, 5]] # 9

head:
  - [-1, 1, nn.Upsample, [None, 2, "nearest"]]
  - [[-1, 6], 1, Concat, [1]] # cat backbone P4
  - [-1, 3, C2f, [512]] # 12

  - [-1, 1, nn.Upsample, [None, 2, "nearest"]]
  - [[-1, 4], 1, Concat, [1]] # cat backbone P3
  - [-1, 3, C2f, [256]] # 15 (P3/8-small)

  - [-1, 1, Conv, [256, 3, 2]]
  - [[-1, 12], 1, Concat, [1]] # cat head P4
  - [-1, 3, C2f, [512]] # 18 (P4/16-medium)

  - [-1, 1, Conv, [512, 3, 2]]
  - [[-1, 9], 1, Concat, [1]] # cat head P5
  - [-1, 3, C2f, [1024]] # 21 (P5/32-large)

  - [[15, 18, 21], 1, Segment, [nc, 32, 256]] # Segment(P3, P4, P5)
"""


# --------------------------------------------------------------------------------------------------------------------
# Synthetic data
# --------------------------------------------------------------------------------------------------------------------
def _background(rng: np.random.Generator, w: int, h: int) -> Image.Image:
    """Grey, textured floor/shelf background: base grey, blurred noise, a few stripes."""
    base = rng.uniform(55, 175)
    tint = rng.uniform(-8, 8, size=3)
    noise = rng.normal(0, rng.uniform(6, 22), size=(h, w, 1))
    img = np.clip(base + tint + noise, 0, 255).astype(np.uint8)
    pil = Image.fromarray(np.repeat(img, 3, axis=2) if img.shape[2] == 1 else img)
    pil = pil.filter(ImageFilter.GaussianBlur(rng.uniform(0.5, 2.0)))
    arr = np.asarray(pil).astype(np.float32)
    arr += tint  # slight colour cast
    # low-frequency illumination gradient
    gy, gx = np.mgrid[0:h, 0:w].astype(np.float32)
    arr += (rng.uniform(-25, 25) * gx / w + rng.uniform(-25, 25) * gy / h)[..., None]
    pil = Image.fromarray(np.clip(arr, 0, 255).astype(np.uint8))
    d = ImageDraw.Draw(pil)
    for _ in range(int(rng.integers(0, 4))):  # shelf edges / floor markings
        c = int(np.clip(base + rng.uniform(-50, 50), 0, 255))
        col = (c, c, c) if rng.random() < 0.7 else (200, 180, 40)  # grey, or yellow floor tape
        width = int(rng.integers(2, 7))
        if rng.random() < 0.5:
            y = int(rng.integers(0, h))
            d.line([(0, y), (w, y)], fill=col, width=width)
        else:
            x = int(rng.integers(0, w))
            d.line([(x, 0), (x, h)], fill=col, width=width)
    return pil


def _box_colour(rng: np.random.Generator, cls: int) -> np.ndarray:
    if cls == 0:  # kraft brown
        c = np.array([181, 137, 90], np.float32) + rng.uniform(-22, 22) + rng.uniform(-10, 10, size=3)
    else:  # white-ish
        c = np.array([236, 236, 230], np.float32) + rng.uniform(-18, 12) + rng.uniform(-5, 5, size=3)
    return np.clip(c, 0, 255)


def _draw_box(d: ImageDraw.ImageDraw, rng: np.random.Generator, cls: int, x1: int, y1: int, x2: int, y2: int) -> None:
    fill = _box_colour(rng, cls)
    outline = tuple(int(v) for v in fill * rng.uniform(0.45, 0.7))
    lw = int(rng.integers(1, 4))
    d.rectangle([x1, y1, x2 - 1, y2 - 1], fill=tuple(int(v) for v in fill), outline=outline, width=lw)
    bw, bh = x2 - x1, y2 - y1
    # packing tape along the middle (kraft boxes mostly)
    if rng.random() < (0.6 if cls == 0 else 0.2):
        tape = tuple(int(v) for v in np.clip(fill * rng.uniform(0.8, 0.95), 0, 255))
        tw = max(2, bw // 8)
        cx = x1 + bw // 2
        d.rectangle([cx - tw // 2, y1 + lw, cx + tw // 2, y2 - 1 - lw], fill=tape)
    # shipping label patch with barcode-ish stripes
    if rng.random() < 0.7 and bw > 24 and bh > 20:
        lw_ = int(bw * rng.uniform(0.25, 0.45))
        lh_ = int(bh * rng.uniform(0.2, 0.4))
        lx = int(rng.integers(x1 + lw + 1, max(x1 + lw + 2, x2 - lw - lw_ - 1)))
        ly = int(rng.integers(y1 + lw + 1, max(y1 + lw + 2, y2 - lw - lh_ - 1)))
        paper = (250, 250, 245) if cls == 0 else (250, 215, 70) if rng.random() < 0.5 else (120, 170, 230)
        d.rectangle([lx, ly, lx + lw_, ly + lh_], fill=paper)
        for k in range(lx + 2, lx + lw_ - 2, 3):
            if rng.random() < 0.6:
                d.line([(k, ly + 2), (k, ly + lh_ - 2)], fill=(30, 30, 30), width=1)


def draw_scene(rng: np.random.Generator, w: int, h: int, n_min: int = 2, n_max: int = 8, force_both: bool = False):
    """Return (PIL image, [(cls, x1, y1, x2, y2)]) with non-overlapping axis-aligned boxes."""
    img = _background(rng, w, h)
    d = ImageDraw.Draw(img)
    n = int(rng.integers(n_min, n_max + 1))
    boxes: list[tuple[int, int, int, int, int]] = []
    tries = 0
    while len(boxes) < n and tries < 400:
        tries += 1
        bw = int(rng.integers(int(0.1 * w), int(0.38 * w)))
        bh = int(rng.integers(int(0.1 * h), int(0.38 * h)))
        x1 = int(rng.integers(0, w - bw))
        y1 = int(rng.integers(0, h - bh))
        x2, y2 = x1 + bw, y1 + bh
        gap = 3
        if any(not (x2 + gap <= a or b + gap <= x1 or y2 + gap <= c or e + gap <= y1) for _, a, c, b, e in boxes):
            continue
        cls = int(rng.random() < 0.5)
        if force_both and len(boxes) == 1:
            cls = 1 - boxes[0][0]
        boxes.append((cls, x1, y1, x2, y2))
    # shadows first, then boxes
    for _, x1, y1, x2, y2 in boxes:
        s = int(rng.integers(2, 6))
        d.rectangle([x1 + s, y1 + s, x2 - 1 + s, y2 - 1 + s], fill=(35, 35, 35))
    img = img.filter(ImageFilter.GaussianBlur(0.0))
    d = ImageDraw.Draw(img)
    for cls, x1, y1, x2, y2 in boxes:
        _draw_box(d, rng, cls, x1, y1, x2, y2)
    # sensor noise
    arr = np.asarray(img).astype(np.float32) + rng.normal(0, 3.0, size=(h, w, 3))
    return Image.fromarray(np.clip(arr, 0, 255).astype(np.uint8)), boxes


def make_dataset(root: Path, n_train: int, n_val: int, seed: int) -> Path:
    if root.exists():
        shutil.rmtree(root)
    rng = np.random.default_rng(seed)
    sizes = [(320, 240), (320, 240), (300, 200), (256, 256), (240, 320)]
    for split, count in (("train", n_train), ("val", n_val)):
        (root / "images" / split).mkdir(parents=True)
        (root / "labels" / split).mkdir(parents=True)
        for i in range(count):
            w, h = sizes[int(rng.integers(len(sizes)))]
            img, boxes = draw_scene(rng, w, h)
            img.save(root / "images" / split / f"{i:04d}.png")
            lines = []
            for cls, x1, y1, x2, y2 in boxes:
                pts = [(x1, y1), (x2, y1), (x2, y2), (x1, y2)]
                lines.append(f"{cls} " + " ".join(f"{x / w:.6f} {y / h:.6f}" for x, y in pts))
            (root / "labels" / split / f"{i:04d}.txt").write_text("\n".join(lines) + "\n")
    data_yaml = root / "data.yaml"
    data_yaml.write_text(
        f"path: {root}\ntrain: images/train\nval: images/val\nnames:\n"
        + "".join(f"  {k}: {v}\n" for k, v in NAMES.items())
    )
    return data_yaml


# --------------------------------------------------------------------------------------------------------------------
# Helpers
# --------------------------------------------------------------------------------------------------------------------
def ensure_font() -> None:
    """ultralytics wants Arial.ttf in its config dir and would download it; give it matplotlib's DejaVuSans."""
    from ultralytics.utils import USER_CONFIG_DIR

    USER_CONFIG_DIR.mkdir(parents=True, exist_ok=True)
    import matplotlib

    src = Path(matplotlib.get_data_path()) / "fonts" / "ttf" / "DejaVuSans.ttf"
    for name in ("Arial.ttf", "Arial.Unicode.ttf"):
        dst = USER_CONFIG_DIR / name
        if not dst.exists():
            shutil.copyfile(src, dst)


def rle_encode(mask: np.ndarray) -> list[int]:
    """Row-major run lengths of a binary mask, alternating 0-runs and 1-runs, starting with a (maybe empty) 0-run."""
    flat = (mask.reshape(-1) > 0).astype(np.int8)
    runs: list[int] = []
    change = np.flatnonzero(np.diff(flat)) + 1
    edges = np.concatenate([[0], change, [flat.size]])
    if flat.size and flat[0] == 1:
        runs.append(0)
    for a, b in zip(edges[:-1], edges[1:]):
        runs.append(int(b - a))
    assert sum(runs) == flat.size
    return runs


def strip_machine_paths(path: Path, work: Path) -> None:
    """Ultralytics writes the dataset's absolute path into the export's `description`; keep it
    relative to the scratch folder, so the committed fixture names no path of this machine."""
    import onnx

    m = onnx.load(str(path))
    for p in m.metadata_props:
        p.value = p.value.replace(str(work.resolve()) + "/", "").replace(str(work) + "/", "")
    onnx.save(m, str(path))


def onnx_summary(path: Path) -> dict:
    import onnx

    m = onnx.load(str(path))

    def dims(vi):
        return [d.dim_value if d.HasField("dim_value") else d.dim_param for d in vi.type.tensor_type.shape.dim]

    def dtype(vi):
        return onnx.TensorProto.DataType.Name(vi.type.tensor_type.elem_type)

    return {
        "inputs": [{"name": i.name, "shape": dims(i), "dtype": dtype(i)} for i in m.graph.input],
        "outputs": [{"name": o.name, "shape": dims(o), "dtype": dtype(o)} for o in m.graph.output],
        "opset": [{"domain": o.domain, "version": o.version} for o in m.opset_import],
        "ir_version": m.ir_version,
        "metadata_props": {p.key: p.value for p in m.metadata_props},
        "ops": sorted({n.op_type for n in m.graph.node}),
    }


def versions() -> dict:
    import onnx
    import onnxruntime
    import torch
    import ultralytics

    import cv2

    return {
        "ultralytics": ultralytics.__version__,
        "torch": torch.__version__,
        "onnxruntime": onnxruntime.__version__,
        "onnx": onnx.__version__,
        "opencv": cv2.__version__,
        "numpy": np.__version__,
        "python": sys.version.split()[0],
    }


def letterbox_params(image_hw: tuple[int, int]) -> dict:
    """Ask ultralytics' own LetterBox (as the predictor builds it for a static ONNX model) for its parameters."""
    from ultralytics.data.augment import LetterBox

    lb = LetterBox(IMGSZ, auto=False, stride=32)  # predictor: auto=False for static ONNX, center=True, scaleup=True
    p = lb.get_params({"img": np.zeros((*image_hw, 3), np.uint8)})
    return {
        "new_shape_hw": list(p["new_shape"]),
        "ratio": float(p["ratio"][0]),
        "resized_wh": [int(v) for v in p["new_unpad"]],
        "pad_left": int(p["left"]),
        "pad_top": int(p["top"]),
        "pad_right": int(p["right"]),
        "pad_bottom": int(p["bottom"]),
        "pad_value": int(lb.padding_value),
        "center": bool(lb.center),
        "scaleup": bool(lb.scaleup),
        "auto": bool(lb.auto),
        "interpolation": "cv2.INTER_LINEAR",
    }


def input_check(model_path: Path, image_path: Path, conf: float) -> dict:
    """Letterbox the image with ultralytics' LetterBox exactly as the predictor does, run onnxruntime, and return
    small checksums (no tensors): lets the Rust side check its letterbox and its pre-NMS score filter."""
    import cv2
    import onnxruntime as ort
    from ultralytics.data.augment import LetterBox

    bgr = cv2.imread(str(image_path))
    lb = LetterBox(IMGSZ, auto=False, stride=32)(image=bgr)  # HWC BGR uint8, 192x256
    rgb = np.ascontiguousarray(lb[..., ::-1])
    x = rgb.transpose(2, 0, 1)[None].astype(np.float32) / 255.0
    sess = ort.InferenceSession(str(model_path), providers=["CPUExecutionProvider"])
    out0, out1 = sess.run(None, {sess.get_inputs()[0].name: x})
    h, w = rgb.shape[:2]
    pts = [(0, 0), (9, 5), (10, 5), (h // 2, w // 2), (h - 12, w - 1), (h - 11, w - 1), (h - 1, w - 1)]
    check = {
        "letterboxed_rgb_u8_sum": int(rgb.astype(np.int64).sum()),
        "letterboxed_rgb_u8_samples": [{"y": int(y), "x": int(x_), "rgb": [int(v) for v in rgb[y, x_]]} for y, x_ in pts],
        "output0_shape": list(out0.shape),
        "output1_shape": list(out1.shape),
    }
    if out0.shape[1] != 300:  # raw model: anchors whose best class score passes the filter, before NMS
        check["raw_candidates_above_conf"] = int((out0[0, 4 : out0.shape[1] - 32].max(0) > conf).sum())
    else:
        check["nms_rows_above_conf"] = int((out0[0, :, 4] > conf).sum())
    return check


def predict(model_path: Path, image_path: Path, conf: float) -> tuple[list[dict], tuple[int, ...]]:
    from ultralytics import YOLO

    model = YOLO(str(model_path), task="segment")
    res = model.predict(
        str(image_path), imgsz=IMGSZ, conf=conf, iou=IOU, retina_masks=True, device="cpu", verbose=False
    )[0]
    h, w = res.orig_shape
    dets = []
    if res.masks is not None:
        masks = res.masks.data.cpu().numpy()
        assert masks.shape[1:] == (h, w), f"mask shape {masks.shape} != image {(h, w)}"
        mshape = masks.shape
    else:
        masks, mshape = None, (0, h, w)
    boxes = res.boxes
    for i in range(len(boxes)):
        dets.append(
            {
                "class": int(boxes.cls[i].item()),
                "score": float(boxes.conf[i].item()),
                "box_xyxy": [float(v) for v in boxes.xyxy[i].tolist()],
                "mask": {"height": int(h), "width": int(w), "rle": rle_encode(masks[i])},
            }
        )
    return dets, mshape


# --------------------------------------------------------------------------------------------------------------------
def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--work", type=Path, default=Path("../yolo-work"), help="scratch dir (dataset, runs)")
    ap.add_argument("--out", type=Path, default=Path("stages/segment/tests/fixtures/yolo"), help="fixture dir")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--n-train", type=int, default=160)
    ap.add_argument("--n-val", type=int, default=16)
    ap.add_argument("--epochs", type=int, default=60)
    ap.add_argument("--batch", type=int, default=16)
    ap.add_argument("--conf", type=float, default=0.25, help="predict conf (also baked into model_nms.onnx)")
    ap.add_argument("--skip-train", action="store_true", help="reuse WORK/runs/train/weights/best.pt")
    args = ap.parse_args()

    random.seed(args.seed)
    np.random.seed(args.seed)
    work = args.work.resolve()
    out = args.out.resolve()
    work.mkdir(parents=True, exist_ok=True)
    out.mkdir(parents=True, exist_ok=True)

    ensure_font()
    import torch
    from ultralytics import YOLO

    torch.manual_seed(args.seed)
    torch.set_num_threads(max(1, os.cpu_count() or 1))

    run_dir = work / "runs" / "train"
    best = run_dir / "weights" / "best.pt"
    t0 = time.time()
    if not args.skip_train:
        data_yaml = make_dataset(work / "dataset", args.n_train, args.n_val, args.seed)
        cfg = work / "yolov8-seg-tiny.yaml"
        cfg.write_text(MODEL_YAML)
        model = YOLO(str(cfg), task="segment")
        model.train(
            data=str(data_yaml),
            epochs=args.epochs,
            imgsz=TRAIN_IMGSZ,
            batch=args.batch,
            device="cpu",
            workers=0,
            seed=args.seed,
            deterministic=True,
            pretrained=False,
            amp=False,
            plots=False,
            project=str(work / "runs"),
            name="train",
            exist_ok=True,
            patience=0,
            close_mosaic=max(1, args.epochs // 6),
            fliplr=0.5,
            degrees=0.0,
            mixup=0.0,
            verbose=False,
        )
    train_s = time.time() - t0

    # ---- export ----------------------------------------------------------------------------------------------------
    exported = {}
    for kind, nms in (("raw", False), ("nms", True)):
        m = YOLO(str(best), task="segment")  # fresh load: export mutates the head
        f = m.export(format="onnx", imgsz=IMGSZ, nms=nms, conf=args.conf, iou=IOU, simplify=True, dynamic=False,
                     device="cpu", verbose=False)
        dst = out / f"model_{kind}.onnx"
        shutil.move(f, dst)
        strip_machine_paths(dst, work)
        exported[kind] = dst

    # ---- held-out test image ---------------------------------------------------------------------------------------
    rng = np.random.default_rng(10_000 + args.seed)
    img, gt = draw_scene(rng, *TEST_SIZE, n_min=4, n_max=6, force_both=True)
    image_path = out / "image.png"
    img.save(image_path)
    w, h = img.size

    lb = letterbox_params((h, w))
    vers = versions()
    summary = {}
    for kind, path in exported.items():
        dets, mshape = predict(path, image_path, args.conf)
        info = onnx_summary(path)
        summary[kind] = (len(dets), info, mshape)
        doc = {
            "model": path.name,
            "image": image_path.name,
            "image_size": [w, h],
            "imgsz": IMGSZ,
            "conf": args.conf,
            "iou": IOU,
            "retina_masks": True,
            "agnostic_nms": False,
            "max_det": 300,
            "names": {str(k): v for k, v in NAMES.items()},
            "letterbox": lb,
            "check": input_check(path, image_path, args.conf),
            "masks_data_shape": list(mshape),
            "ground_truth_xyxy": [{"class": c, "box_xyxy": [x1, y1, x2, y2]} for c, x1, y1, x2, y2 in gt],
            "versions": vers,
            "onnx": {k: info[k] for k in ("inputs", "outputs", "opset", "metadata_props")},
            "detections": dets,
        }
        (out / f"expected_{kind}.json").write_text(json.dumps(doc, indent=1) + "\n")

    print(json.dumps({"train_seconds": round(train_s, 1), "versions": vers, "letterbox": lb}, indent=1))
    for kind, (n, info, mshape) in summary.items():
        print(f"== {kind}: {n} detections, masks.data shape {mshape}")
        print(json.dumps({k: info[k] for k in ("inputs", "outputs", "opset", "ir_version", "metadata_props")},
                         indent=1))
        print("ops:", info["ops"])
    print("gt:", gt)


if __name__ == "__main__":
    main()
