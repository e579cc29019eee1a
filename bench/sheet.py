"""A contact sheet of the shared scanned meshes rendered on the shared real tabletop frames.

Normalises the shared data's textured scans (the set ``bench/appearance.py`` calls
``scanned``), renders ``--frames`` frames of 3 of them each on the ``uoc_tabletop_demo``
frames (which show real objects too) with ``kgdata render``'s default appearance, and tiles
the colour images into one PNG (the README's picture).

    KGDATA_TEST_DATA=../shared/data .venv/bin/python bench/sheet.py \
        [--out docs/scanned_on_real_tables.png] [--frames 6] [--seed 1] [--tone clip]
        [--contact 0]
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
from pathlib import Path

os.environ.setdefault("PYOPENGL_PLATFORM", "egl")

import cv2  # noqa: E402
import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
from appearance import DATA, scanned_models  # noqa: E402

from kgdata.batch.executors import LocalExecutor  # noqa: E402
from kgdata.config import LightConfig, NormalizeConfig, RenderConfig  # noqa: E402
from kgdata.normalize.stage import run_normalize  # noqa: E402
from kgdata.render.stage import run_render  # noqa: E402


def tile(images: list[np.ndarray], columns: int, width: int) -> np.ndarray:
    """(H, W, 3) uint8 grid of RGB ``images`` resized to ``width`` px wide, ``columns`` a row."""
    thumbs = [cv2.resize(i, (width, round(i.shape[0] * width / i.shape[1])),
                         interpolation=cv2.INTER_AREA) for i in images]
    while len(thumbs) % columns:
        thumbs.append(np.zeros_like(thumbs[0]))
    return np.vstack([np.hstack(thumbs[r:r + columns]) for r in range(0, len(thumbs), columns)])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("docs/scanned_on_real_tables.png"))
    parser.add_argument("--frames", type=int, default=6)
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--columns", type=int, default=3)
    parser.add_argument("--width", type=int, default=400, help="px per frame in the sheet")
    defaults = LightConfig()  # the render's own, unless given
    parser.add_argument("--tone", choices=("shoulder", "clip"), default=defaults.tone)
    parser.add_argument("--contact", type=float, default=defaults.contact)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        run_normalize(NormalizeConfig(), scanned_models(tmp / "raw"), tmp / "models",
                      LocalExecutor(2), figure=False)
        config = RenderConfig(models=[tmp / "models"],
                              backgrounds=[DATA / "rgbd" / "uoc_tabletop_demo"],
                              frames=args.frames, frames_per_scene=1, objects=3,
                              min_visible_px=400, seed=args.seed, contact_sheet=False,
                              lights=LightConfig(tone=args.tone, contact=args.contact))
        run_render(config, tmp / "render", LocalExecutor(2))
        images = [cv2.imread(str(p))[:, :, ::-1]
                  for p in sorted((tmp / "render").glob("*/*_color.png"))]
    args.out.parent.mkdir(parents=True, exist_ok=True)
    sheet = tile(images, args.columns, args.width)
    cv2.imwrite(str(args.out), cv2.cvtColor(sheet, cv2.COLOR_RGB2BGR),
                [cv2.IMWRITE_PNG_COMPRESSION, 9])
    print(f"{args.out}: {len(images)} frames, {args.out.stat().st_size / 1e6:.2f} MB")


if __name__ == "__main__":
    main()
