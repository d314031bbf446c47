"""The pooling encoder's step on a batch: the out-of-place arithmetic it had against ``PreprocessEncoder.encode``.

``pooled-linear``'s batch latency is mostly the encoder's arithmetic on 1,000 float64 frames (160 MB a copy).
The reference below is the earlier ``encode`` (a new tensor for every scale and rounding); ``encode`` now rounds
and scales in place on the tensors it has just made. Both give the same codes (checked here); medians of
``--repeats`` runs, side by side in one process.

    python benchmarks/encoder_speed.py
"""

from __future__ import annotations

import argparse
import datetime
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

# isort: off
import torch  # noqa: E402
import torch.nn.functional as F  # noqa: E402
from benchmarks.cnn_speed import median_seconds  # noqa: E402
from benchmarks.markdown import publish  # noqa: E402
from p2t.models.encoders import PreprocessEncoder  # noqa: E402
# isort: on

SECTION = "## The pooling encoder on a batch (`benchmarks/encoder_speed.py`)"


def out_of_place(encoder: PreprocessEncoder, images: torch.Tensor) -> torch.Tensor:
    """The earlier ``PreprocessEncoder.encode`` (blur and threshold branches left out, as in ``pooled-linear``),
    with the same checks and reshapes: ``(B, F, H, W) -> (B, p')``."""
    batch, frames = images.shape[0], images.shape[1]
    codes = (images * 255.0).round().reshape(batch * frames, 1, images.shape[2], images.shape[3])
    if encoder.blur_kernel > 1:
        raise NotImplementedError("the reference covers the pooling encoder only")
    if encoder.downsample > 1:
        codes = F.avg_pool2d(codes, encoder.downsample).round()
    if encoder.threshold:
        raise NotImplementedError("the reference covers the pooling encoder only")
    return (codes / 255.0).reshape(batch, -1)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--batches", type=int, nargs="+", default=[1, 1000])
    parser.add_argument("--repeats", type=int, default=9)
    args = parser.parse_args()
    encoder = PreprocessEncoder(height=125, width=160, downsample=5).double()
    rows = []
    for batch in args.batches:
        images = torch.randint(0, 256, (batch, 1, 125, 160), dtype=torch.float64) / 255.0
        if not torch.equal(encoder.encode(images), out_of_place(encoder, images)):
            raise SystemExit("the two paths disagree")
        before = 1e3 * median_seconds(lambda images=images: out_of_place(encoder, images), args.repeats)
        after = 1e3 * median_seconds(lambda images=images: encoder.encode(images), args.repeats)
        rows.append(f"| {batch:,} | {before:.3f} | {after:.3f} | {before / after:.2f}× |")
    publish(SECTION, [f"Run {datetime.date.today().isoformat()} on {torch.get_num_threads()} threads: 125×160 float64 "
                      "frames pooled 5×5 (the compare's `pooled-linear` encoder), median ms of "
                      f"{args.repeats} runs; the same codes on both paths.", "",
                      "| frames | out of place (ms) | in place, `encode` (ms) | speed-up |", "|---|---|---|---|",
                      *rows])


if __name__ == "__main__":
    main()
