#!/usr/bin/env python3
"""Independent re-implementation (numpy + onnxruntime + cv2.resize, no torch, no ultralytics) of what ultralytics
8.4.x does for a YOLOv8-seg ONNX model with retina_masks=True, checked against expected_{raw,nms}.json.

It is the reference recipe for the Rust decoder:
  letterbox (cv2 INTER_LINEAR resize, centred, pad 114, Python round) -> BGR->RGB, /255, NCHW
  raw:  score = max over class channels (already sigmoided), keep score > conf, xywh->xyxy,
        class-aware NMS (greedy, IoU > iou suppresses, descending score), max_det 300
  nms:  rows of output0 with score > conf (already NMSed, xyxy)
  boxes: minus pad, divided by per-axis gain (new_w / w, new_h / h), clipped to [0, w] / [0, h]
  masks: logits = coeffs @ protos (48x64); bilinear x f (f = 4 // gcd(4, pad_h_total | pad_w_total | ... // 2));
         crop letterbox content; bilinear to (h, w); > 0; zero outside the box (col >= x1 and col < x2, same rows).

Usage: python verify_numpy.py stages/segment/tests/fixtures/yolo
"""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path

import cv2
import numpy as np
import onnxruntime as ort


def py_round(x: float) -> int:
    return int(round(x))  # Python round: half to even


def letterbox(img_bgr: np.ndarray, new_hw: tuple[int, int]):
    h, w = img_bgr.shape[:2]
    r = min(new_hw[0] / h, new_hw[1] / w)
    new_w, new_h = max(py_round(w * r), 1), max(py_round(h * r), 1)
    dw, dh = (new_hw[1] - new_w) / 2, (new_hw[0] - new_h) / 2
    top, bottom = py_round(dh - 0.1), py_round(dh + 0.1)
    left, right = py_round(dw - 0.1), py_round(dw + 0.1)
    if (w, h) != (new_w, new_h):
        img_bgr = cv2.resize(img_bgr, (new_w, new_h), interpolation=cv2.INTER_LINEAR)
    img = cv2.copyMakeBorder(img_bgr, top, bottom, left, right, cv2.BORDER_CONSTANT, value=(114, 114, 114))
    return img, (new_w, new_h, left, top)


def bilinear(x: np.ndarray, out_h: int, out_w: int) -> np.ndarray:
    """torch.nn.functional.interpolate(mode='bilinear', align_corners=False, antialias=False) on (N, H, W) float32."""
    n, in_h, in_w = x.shape

    def axis(out_n, in_n):
        scale = np.float32(in_n / out_n)
        src = (np.arange(out_n, dtype=np.float32) + np.float32(0.5)) * scale - np.float32(0.5)
        src = np.maximum(src, np.float32(0))
        i0 = np.floor(src).astype(np.int64)
        i0 = np.minimum(i0, in_n - 1)
        i1 = np.minimum(i0 + 1, in_n - 1)
        lam = (src - i0).astype(np.float32)
        return i0, i1, lam

    y0, y1, ly = axis(out_h, in_h)
    x0, x1, lx = axis(out_w, in_w)
    top = x[:, y0][:, :, x0] * (1 - lx) + x[:, y0][:, :, x1] * lx
    bot = x[:, y1][:, :, x0] * (1 - lx) + x[:, y1][:, :, x1] * lx
    return (top * (1 - ly)[None, :, None] + bot * ly[None, :, None]).astype(np.float32)


def nms(boxes: np.ndarray, scores: np.ndarray, iou: float) -> list[int]:
    order = np.argsort(-scores, kind="stable")
    keep = []
    while order.size:
        i = order[0]
        keep.append(int(i))
        rest = order[1:]
        xx1 = np.maximum(boxes[i, 0], boxes[rest, 0])
        yy1 = np.maximum(boxes[i, 1], boxes[rest, 1])
        xx2 = np.minimum(boxes[i, 2], boxes[rest, 2])
        yy2 = np.minimum(boxes[i, 3], boxes[rest, 3])
        inter = np.clip(xx2 - xx1, 0, None) * np.clip(yy2 - yy1, 0, None)
        area = lambda b: (b[..., 2] - b[..., 0]) * (b[..., 3] - b[..., 1])  # noqa: E731
        ious = inter / (area(boxes[i]) + area(boxes[rest]) - inter)
        order = rest[ious <= iou]
    return keep


def rle(mask: np.ndarray) -> list[int]:
    flat = mask.reshape(-1).astype(np.int8)
    edges = np.concatenate([[0], np.flatnonzero(np.diff(flat)) + 1, [flat.size]])
    runs = [0] if flat[0] == 1 else []
    return runs + [int(b - a) for a, b in zip(edges[:-1], edges[1:])]


def decode(fixture: Path, exp: dict) -> tuple[np.ndarray, list[dict]]:
    img = cv2.imread(str(fixture / exp["image"]))  # BGR, like ultralytics' LoadImagesAndVideos
    h, w = img.shape[:2]
    ih, iw = exp["imgsz"]
    lb, (new_w, new_h, left, top) = letterbox(img, (ih, iw))
    x = lb[..., ::-1].transpose(2, 0, 1)[None].astype(np.float32) / 255.0
    sess = ort.InferenceSession(str(fixture / exp["model"]), providers=["CPUExecutionProvider"])
    out0, protos = sess.run(None, {sess.get_inputs()[0].name: x})
    nc = len(exp["names"])
    conf, iou = exp["conf"], exp["iou"]
    if out0.shape[1] == 300 and out0.shape[2] == 6 + 32:  # nms=True export: [1, 300, x1 y1 x2 y2 score cls 32]
        rows = out0[0]
        rows = rows[rows[:, 4] > conf][:300]
        boxes, scores, cls, coef = rows[:, :4].copy(), rows[:, 4], rows[:, 5].astype(int), rows[:, 6:]
    else:  # raw: [1, 4 + nc + 32, N]
        p = out0[0].T
        sc = p[:, 4 : 4 + nc]
        keep = sc.max(1) > conf
        p, sc = p[keep], sc[keep]
        cls, scores = sc.argmax(1), sc.max(1)
        cx, cy, bw, bh = p[:, 0], p[:, 1], p[:, 2], p[:, 3]
        boxes = np.stack([cx - bw / 2, cy - bh / 2, cx + bw / 2, cy + bh / 2], 1)
        k = nms(boxes + cls[:, None] * 7680.0, scores, iou)[:300]
        boxes, scores, cls, coef = boxes[k], scores[k], cls[k], p[k, 4 + nc :]
    # boxes -> original image pixels (ops.scale_boxes, ratio_pad=None)
    gx, gy = new_w / w, new_h / h
    boxes[:, [0, 2]] = np.clip((boxes[:, [0, 2]] - left) / gx, 0, w)
    boxes[:, [1, 3]] = np.clip((boxes[:, [1, 3]] - top) / gy, 0, h)
    # masks (ops.process_mask_native)
    _, c, mh, mw = protos.shape
    logits = (coef @ protos[0].reshape(c, -1)).reshape(-1, mh, mw).astype(np.float32)
    gain = min(4 * mh / h, 4 * mw / w)
    pad = (4 * mh - max(py_round(h * gain), 1)) | (4 * mw - max(py_round(w * gain), 1))
    f = 4 // math.gcd(4, pad | pad // 2)
    if f > 1:
        logits = bilinear(logits, mh * f, mw * f)
    # ops.scale_masks: crop the letterbox content then resize to (h, w)
    H1, W1 = logits.shape[1:]
    g = min(H1 / h, W1 / w)
    pw, ph = (W1 - max(py_round(w * g), 1)) / 2, (H1 - max(py_round(h * g), 1)) / 2
    t, l_ = py_round(ph - 0.1), py_round(pw - 0.1)
    b, r = t + max(py_round(h * g), 1), l_ + max(py_round(w * g), 1)
    masks = bilinear(logits[:, t:b, l_:r], h, w) > 0
    cols, rows_ = np.arange(w)[None, None, :], np.arange(h)[None, :, None]
    x1, y1, x2, y2 = (boxes[:, i, None, None] for i in range(4))
    masks &= (cols >= x1) & (cols < x2) & (rows_ >= y1) & (rows_ < y2)
    keep = masks.reshape(len(masks), -1).any(1)
    dets = [
        {"class": int(cls[i]), "score": float(scores[i]), "box_xyxy": boxes[i].tolist(), "mask": masks[i]}
        for i in range(len(masks))
        if keep[i]
    ]
    return x, dets


def main() -> int:
    fixture = Path(sys.argv[1] if len(sys.argv) > 1 else "stages/segment/tests/fixtures/yolo")
    ok = True
    for kind in ("raw", "nms"):
        exp = json.loads((fixture / f"expected_{kind}.json").read_text())
        _, dets = decode(fixture, exp)
        ed = exp["detections"]
        print(f"{kind}: {len(dets)} decoded vs {len(ed)} expected")
        ok &= len(dets) == len(ed)
        for d, e in zip(dets, ed):
            db = max(abs(a - b) for a, b in zip(d["box_xyxy"], e["box_xyxy"]))
            m = rle(d["mask"])
            em = np.zeros(e["mask"]["height"] * e["mask"]["width"], bool)
            pos, val = 0, False
            for n in e["mask"]["rle"]:
                em[pos : pos + n] = val
                pos, val = pos + n, not val
            diff = int((d["mask"].reshape(-1) != em).sum())
            print(
                f"  class {d['class']}/{e['class']} score {d['score']:.6f}/{e['score']:.6f} "
                f"max|box diff| {db:.2e} mask pixels differing {diff} of {em.sum()} (rle equal: {m == e['mask']['rle']})"
            )
            ok &= d["class"] == e["class"] and abs(d["score"] - e["score"]) < 1e-4 and db < 1e-2 and diff <= 2
    print("OK" if ok else "MISMATCH")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
