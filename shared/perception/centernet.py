"""A small single-stage detector, CenterNet-style ("Objects as Points", Zhou et al. 2019), in torch.

Why this design (docs/detector.md has the measurements): the paper's YOLOv3 needs ImageNet weights
and a GPU; we train on two CPU cores with nothing downloaded, and the detector must label a 400x300
frame in at most 15 ms on one core, so that a kitchen's states take seconds. CenterNet needs no
anchors (a 3x3 max-pool picks the peaks), which keeps the code and its decoding short; a per-class NMS
after it (`nms`) drops the extra peaks a large object can leave.
Objects here are flat-shaded shapes whose classes differ by shape, size and colour, so a narrow
plain-convolution backbone is enough; an FPN-style top-down path brings the coarse stages' context
(a sink against a counter) to the output stride.

The network: a stride-2 stem, four stages of two 3x3 convolutions (the first of each strided), a
top-down path of 1x1 laterals and nearest upsampling to `output_stride`, and one shared 3x3 head
convolution ending in three 1x1 outputs: per-class centre heat maps, box sizes and the centre's
sub-cell offset. Batch norm is folded into the convolutions for inference (`fold_batchnorm`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from ctxnav.perception.thresholds import Threshold, class_thresholds
from ctxnav.world.boxes import CLASS_ID, X1, X2, Y1, Y2
from ctxnav.world.classes import CLASS_NAMES

HEAT_PRIOR = 0.1  # the heat maps' initial probability (CenterNet's -2.19 bias)


@dataclass(frozen=True)
class DetectorConfig:
    """The network's shape and the frames it reads; saved with its weights, checked on load."""

    num_classes: int = len(CLASS_NAMES)  # every class of the world's table (one detector for all rooms)
    frame_width: int = 400  # the frames it labels (the paper's 400x300)
    frame_height: int = 300
    input_scale: float = 1.0  # frames are resized by this before the network (fewer pixels, less time)
    widths: tuple[int, ...] = (16, 32, 64, 128, 192)  # channels of the stem and of the stages (strides 2..32)
    head_width: int = 64  # channels of the top-down path and the head
    output_stride: int = 8  # heat-map cell in input pixels (8: 50x38 cells at 400x300)
    max_detections: int = 100  # peaks kept per frame, highest scores first

    def __post_init__(self) -> None:
        if self.num_classes < 1:
            raise ValueError(f"detector.num_classes must be >= 1, got {self.num_classes}")
        if not 0.1 <= self.input_scale <= 2.0:
            raise ValueError(f"detector.input_scale must be in [0.1, 2], got {self.input_scale}")
        if len(self.widths) < 3 or min(self.widths) < 1:
            raise ValueError(f"detector.widths needs >= 3 positive channel counts, got {self.widths}")
        strides = [2 ** (i + 1) for i in range(len(self.widths))]
        if self.output_stride not in strides[1:]:
            raise ValueError(f"detector.output_stride must be one of {strides[1:]}, got {self.output_stride}")
        if self.head_width < 1 or self.max_detections < 1:
            raise ValueError("detector.head_width and detector.max_detections must be >= 1")

    @property
    def input_size(self) -> tuple[int, int]:
        """(width, height) of the network's input, a multiple of the coarsest stride."""
        coarse = 2 ** len(self.widths)
        w = max(coarse, round(self.frame_width * self.input_scale / coarse) * coarse)
        h = max(coarse, round(self.frame_height * self.input_scale / coarse) * coarse)
        return w, h


def _conv(c_in: int, c_out: int, stride: int = 1) -> nn.Sequential:
    return nn.Sequential(nn.Conv2d(c_in, c_out, 3, stride, 1, bias=False), nn.BatchNorm2d(c_out), nn.ReLU(inplace=True))


class CenterNet(nn.Module):
    """(N, 3, H, W) float frames in [0, 1] -> heat logits (N, C, h, w), sizes (N, 2, h, w), offsets (N, 2, h, w)."""

    def __init__(self, config: DetectorConfig = DetectorConfig()) -> None:
        super().__init__()
        self.config = config
        w = config.widths
        self.stem = _conv(3, w[0], 2)
        self.stages = nn.ModuleList(nn.Sequential(_conv(a, b, 2), _conv(b, b)) for a, b in zip(w[:-1], w[1:]))
        self.out_level = int(math.log2(config.output_stride)) - 2  # index into the stages' outputs
        self.laterals = nn.ModuleList(nn.Conv2d(c, config.head_width, 1) for c in w[1 + self.out_level :])
        self.head = _conv(config.head_width, config.head_width)
        self.heat = nn.Conv2d(config.head_width, config.num_classes, 1)
        self.size = nn.Conv2d(config.head_width, 2, 1)
        self.offset = nn.Conv2d(config.head_width, 2, 1)
        nn.init.constant_(self.heat.bias, -math.log((1 - HEAT_PRIOR) / HEAT_PRIOR))

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        x = self.stem(x)
        levels = []
        for stage in self.stages:
            x = stage(x)
            levels.append(x)
        levels = levels[self.out_level :]
        y = self.laterals[-1](levels[-1])
        for lateral, level in zip(reversed(self.laterals[:-1]), reversed(levels[:-1])):
            y = lateral(level) + F.interpolate(y, size=level.shape[-2:], mode="nearest")
        y = self.head(y)
        return self.heat(y), self.size(y), self.offset(y)

    @torch.no_grad()
    def fold_batchnorm(self) -> CenterNet:
        """Fold each BatchNorm into the convolution before it (inference only): same outputs, less time."""
        for module in self.modules():
            if isinstance(module, nn.Sequential) and len(module) == 3 and isinstance(module[1], nn.BatchNorm2d):
                conv, bn = module[0], module[1]
                scale = bn.weight / torch.sqrt(bn.running_var + bn.eps)
                conv.weight.mul_(scale.view(-1, 1, 1, 1))
                conv.bias = nn.Parameter(bn.bias - bn.running_mean * scale)
                module[1] = nn.Identity()
        return self.eval()


def preprocess(frames: np.ndarray, config: DetectorConfig) -> torch.Tensor:
    """(N, H, W, 3) uint8 RGB frames -> the network's (N, 3, h, w) float input in [0, 1], channels-last."""
    size = config.input_size
    resized = frames if frames.shape[2:0:-1] == size else np.stack([_resize(f, size) for f in frames])
    x = torch.from_numpy(np.ascontiguousarray(resized)).permute(0, 3, 1, 2).float().div_(255.0)
    return x.contiguous(memory_format=torch.channels_last)


def _resize(frame: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    import cv2

    return cv2.resize(frame, size, interpolation=cv2.INTER_AREA)


# -- training targets and loss ---------------------------------------------------------------------
def gaussian_radius(height: float, width: float, min_overlap: float = 0.7) -> float:
    """CenterNet's radius: how far a corner may move with the box still at `min_overlap` IoU."""
    b1 = height + width
    r1 = (b1 + math.sqrt(b1**2 - 4 * width * height * (1 - min_overlap) / (1 + min_overlap))) / 2
    b2 = 2 * (height + width)
    r2 = (b2 + math.sqrt(b2**2 - 16 * (1 - min_overlap) * width * height)) / 2
    a3 = 4 * min_overlap
    b3 = -2 * min_overlap * (height + width)
    r3 = (b3 + math.sqrt(b3**2 - 4 * a3 * (min_overlap - 1) * width * height)) / 2
    return min(r1, r2, r3)


@dataclass
class Targets:
    """What the network should output for a batch (one row per frame)."""

    heat: torch.Tensor  # (N, C, h, w) Gaussian peaks at object centres, 1 at each centre cell
    index: torch.Tensor  # (N, K) int64: flat cell index of each object's centre (padding: 0)
    size: torch.Tensor  # (N, K, 2) box width and height in output cells
    offset: torch.Tensor  # (N, K, 2) centre minus its cell's corner, in cells
    mask: torch.Tensor  # (N, K) float: 1 for real objects, 0 for padding


def make_targets(boxes: list[np.ndarray], config: DetectorConfig, frame_size: tuple[int, int]) -> Targets:
    """Targets for each frame's boxes (`BOX_COLUMNS` rows, in `frame_size` = (W, H) pixels)."""
    in_w, in_h = config.input_size
    out_w, out_h = in_w // config.output_stride, in_h // config.output_stride
    sx, sy = out_w / frame_size[0], out_h / frame_size[1]
    k = max(1, max(len(b) for b in boxes))
    n = len(boxes)
    heat = np.zeros((n, config.num_classes, out_h, out_w), np.float32)
    index = np.zeros((n, k), np.int64)
    size = np.zeros((n, k, 2), np.float32)
    offset = np.zeros((n, k, 2), np.float32)
    mask = np.zeros((n, k), np.float32)
    ys, xs = np.mgrid[0:out_h, 0:out_w]
    for i, frame in enumerate(boxes):
        for j, box in enumerate(frame):
            w, h = (box[X2] - box[X1]) * sx, (box[Y2] - box[Y1]) * sy
            cx, cy = (box[X1] + box[X2]) / 2 * sx, (box[Y1] + box[Y2]) / 2 * sy
            cell_x, cell_y = min(int(cx), out_w - 1), min(int(cy), out_h - 1)
            radius = max(0, int(gaussian_radius(h, w)))
            sigma = (2 * radius + 1) / 6
            peak = np.exp(-((xs - cell_x) ** 2 + (ys - cell_y) ** 2) / (2 * sigma**2))
            peak[np.abs(xs - cell_x) > radius] = 0
            peak[np.abs(ys - cell_y) > radius] = 0
            np.maximum(heat[i, box[CLASS_ID]], peak, out=heat[i, box[CLASS_ID]])
            index[i, j] = cell_y * out_w + cell_x
            size[i, j] = w, h
            offset[i, j] = cx - cell_x, cy - cell_y
            mask[i, j] = 1.0
    return Targets(*(torch.from_numpy(a) for a in (heat, index, size, offset, mask)))


@dataclass
class Losses:
    total: torch.Tensor
    heat: float
    size: float
    offset: float


SIZE_WEIGHT = 0.1  # CenterNet's weights of the size and offset L1 losses against the focal loss
OFFSET_WEIGHT = 1.0


FOCAL_EPS = 1e-4  # predictions are clamped to [eps, 1 - eps] before the logarithms (CenterNet's own)
FOCAL_CHUNK = 1 << 17  # cells per pass of the fused loss: its temporaries stay in the CPU's caches


class FocalHeatLoss(torch.autograd.Function):
    """The penalty-reduced focal loss of heat logits against Gaussian targets (CenterNet: -log(p)
    (1 - p)^2 at object centres, -log(1 - p) p^2 (1 - gt)^4 elsewhere), summed and divided by the
    number of centres (at least 1), with its gradient written out.

    Why not autograd: the heat maps are most of a training step's memory traffic (108 classes x every
    cell), and autograd runs about fifteen full passes over them forward and back, each saving a
    tensor. Here one pass per cache-sized chunk gives the loss and the gradient together: about 3x
    less time (a stride-4 step was three quarters loss; docs/benchmarks.md). Tested against the
    autograd formula (loss and gradient to float rounding)."""

    @staticmethod
    def forward(ctx, logits: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
        x = logits.detach().float().contiguous().view(-1)
        gt = target.contiguous().view(-1)
        grad = torch.empty_like(x)
        total = torch.zeros((), dtype=torch.float64)
        centres = 0
        for a in range(0, len(x), FOCAL_CHUNK):
            loss, grad[a : a + FOCAL_CHUNK], n = _focal_chunk(x[a : a + FOCAL_CHUNK], gt[a : a + FOCAL_CHUNK])
            total += loss
            centres += n
        centres = max(centres, 1)
        ctx.save_for_backward(grad.view(logits.shape).div_(centres))
        ctx.dtype = logits.dtype
        return (total / centres).float()

    @staticmethod
    def backward(ctx, grad_output: torch.Tensor) -> tuple[torch.Tensor, None]:
        (grad,) = ctx.saved_tensors
        return (grad * grad_output).to(ctx.dtype), None


def _focal_chunk(x: torch.Tensor, gt: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, int]:
    """(summed loss, d loss / d x, number of centres) of flat logits `x` against targets `gt`. With q
    the clamped probability of the right answer (p at a centre, 1 - p elsewhere), r = 1 - q and w = 1
    at a centre or (1 - gt)^4 elsewhere, both terms are -log(q) r^2 w; its derivative in the clamped
    p is -/+ w r (r / q - 2 log q) (centres / elsewhere), times p (1 - p) where the clamp lets it
    through."""
    p = torch.sigmoid(x)
    centre = gt == 1
    q = p.clamp(FOCAL_EPS, 1 - FOCAL_EPS)
    q = torch.where(centre, q, 1 - q)
    r = 1 - q
    log_q = q.log()
    w = (1 - gt).square_().square_().masked_fill_(centre, 1.0)
    rw = r * w
    loss = -(log_q * r * rw).sum()
    grad = r.div_(q).sub_(log_q.mul_(2)).mul_(rw)
    grad = torch.where(centre, -grad, grad)
    grad.mul_(p * (1 - p)).mul_((p >= FOCAL_EPS) & (p <= 1 - FOCAL_EPS))
    return loss, grad, int(centre.sum())


def detection_loss(outputs: tuple[torch.Tensor, torch.Tensor, torch.Tensor], targets: Targets) -> Losses:
    """CenterNet's loss: penalty-reduced focal loss on the heat maps (alpha 2, beta 4) per object,
    plus L1 on the size and offset read at each object's centre cell."""
    heat_logits, size_map, offset_map = outputs
    heat = FocalHeatLoss.apply(heat_logits, targets.heat)

    def at_centres(m: torch.Tensor) -> torch.Tensor:  # (N, 2, h, w) -> (N, K, 2)
        flat = m.float().flatten(2)
        return flat.gather(2, targets.index[:, None, :].expand(-1, 2, -1)).transpose(1, 2)

    mask = targets.mask[..., None]
    norm = mask.sum().clamp(min=1.0)
    size = (torch.abs(at_centres(size_map) - targets.size) * mask).sum() / norm
    offset = (torch.abs(at_centres(offset_map) - targets.offset) * mask).sum() / norm
    total = heat + SIZE_WEIGHT * size + OFFSET_WEIGHT * offset
    return Losses(total, heat.item(), size.item(), offset.item())


# -- decoding --------------------------------------------------------------------------------------
def decode(
    outputs: tuple[torch.Tensor, torch.Tensor, torch.Tensor],
    config: DetectorConfig,
    threshold: Threshold,
    nms_iou: float = 0.0,
) -> list[np.ndarray]:
    """Each frame's detections (`ctxnav.perception.metrics.DETECTION_COLUMNS`: class, x1, y1, x2, y2,
    score) in frame pixels, score >= `threshold` (one, or one per class), at most `max_detections`,
    best first, then per-class NMS at `nms_iou` (0: none)."""
    heat_logits, size_map, offset_map = outputs
    heat = torch.sigmoid(heat_logits.float()).contiguous()
    n, c, h, w = heat.shape
    # float32, the scores' own type, so a threshold set just above a score (none kept) stays above it
    floor = torch.from_numpy(class_thresholds(threshold, c).astype(np.float32)).view(c, 1, 1)
    sx, sy = config.frame_width / w, config.frame_height / h
    frames = []
    for i in range(n):
        # Only cells at or above the threshold can be kept, and they are few: testing those for a local
        # peak (no higher score in the 3x3 around, max_pool2d's rule; an edge cell's outside neighbours
        # clamp to cells of the same window) is exact and skips the pooling of every cell, which cost
        # most of a stride-4 frame's time (docs/benchmarks.md).
        cls, cy, cx = (heat[i] >= floor).nonzero(as_tuple=True)
        scores = heat[i, cls, cy, cx]
        highest = scores.clone()
        for dy in (-1, 0, 1):
            ny = (cy + dy).clamp(0, h - 1)
            for dx in (-1, 0, 1):
                if dy or dx:
                    torch.maximum(highest, heat[i, cls, ny, (cx + dx).clamp(0, w - 1)], out=highest)
        peak = highest == scores
        scores, order = scores[peak].topk(min(config.max_detections, int(peak.sum())))
        cls, cy, cx = cls[peak][order], cy[peak][order], cx[peak][order]
        size, offset = size_map[i, :, cy, cx].float(), offset_map[i, :, cy, cx].float()
        x = ((cx + offset[0]) * sx).clamp(0, config.frame_width)
        y = ((cy + offset[1]) * sy).clamp(0, config.frame_height)
        # at least a pixel wide: the centre is what the context grid reads, even where the size is untrained
        half_w = (size[0] * sx / 2).clamp(min=0.5)
        half_h = (size[1] * sy / 2).clamp(min=0.5)
        box = [cls.float(), (x - half_w).clamp(min=0), (y - half_h).clamp(min=0)]
        box += [(x + half_w).clamp(max=config.frame_width), (y + half_h).clamp(max=config.frame_height), scores]
        frames.append(nms(torch.stack(box, dim=-1).numpy().astype(np.float32), nms_iou))
    return frames


def nms(detections: np.ndarray, iou: float) -> np.ndarray:
    """Greedy per-class non-maximum suppression of (K, 6) detections, best first: a detection that
    overlaps a higher-scoring one of its class by more than `iou` is dropped (0: keep all). Why: the
    3x3 peak test keeps neighbouring peaks of one large object, each but one a false positive (per-class
    NMS at 0.3 raised test F1 by 0.019, docs/detector.md)."""
    if iou <= 0 or len(detections) < 2:
        return detections
    d = detections[np.argsort(-detections[:, 5], kind="stable")]
    x1, y1, x2, y2 = d[:, 1], d[:, 2], d[:, 3], d[:, 4]
    area = (x2 - x1) * (y2 - y1)
    keep = np.ones(len(d), dtype=bool)
    for k in range(len(d)):
        if keep[k]:
            later = np.flatnonzero(keep & (d[:, 0] == d[k, 0]) & (np.arange(len(d)) > k))
            w = np.clip(np.minimum(x2[k], x2[later]) - np.maximum(x1[k], x1[later]), 0, None)
            h = np.clip(np.minimum(y2[k], y2[later]) - np.maximum(y1[k], y1[later]), 0, None)
            overlap = w * h / (area[k] + area[later] - w * h)
            keep[later[overlap > iou]] = False
    return d[keep]
