"""docs/figures/housecat6d_synthetic.png: one frame of the synthetic HouseCat6D tree (colour, depth, instances).

python -m agpose.data.synthetic /tmp/hc6d --layout housecat6d
python docs/figures/make_housecat6d_figure.py /tmp/hc6d
"""

import sys
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
from PIL import Image

plt.switch_backend("Agg")

root = Path(sys.argv[1])
scene = root / "test_scene1"
rgb = np.asarray(Image.open(scene / "rgb" / "000000.png").convert("RGB"))
depth = np.asarray(Image.open(scene / "depth" / "000000.png")).astype(np.float32) / 1000.0
inst = np.asarray(Image.open(scene / "instance" / "000000.png"))
inst = inst[..., 0] if inst.ndim == 3 else inst
names = {int(line.split()[0]): line.split()[2].split("-")[0] for line in (scene / "meta.txt").read_text().splitlines()}
fig, axes = plt.subplots(1, 3, figsize=(13.5, 3.8))
axes[0].imshow(rgb)
axes[0].set_title(f"rgb/000000.png ({rgb.shape[1]}x{rgb.shape[0]})")
shown = axes[1].imshow(np.where(depth > 0, depth, np.nan), cmap="viridis")
fig.colorbar(shown, ax=axes[1], fraction=0.035, label="m")
axes[1].set_title("depth/000000.png")
axes[2].imshow(np.where(np.isin(inst, list(names)), inst, 0), cmap="tab10", interpolation="nearest")
for i, name in names.items():
    v, u = np.nonzero(inst == i)
    if len(v):
        axes[2].text(u.mean(), v.mean(), name, color="white", ha="center", va="center", fontsize=8)
axes[2].set_title("instance/000000.png (meta.txt names)")
for ax in axes:
    ax.axis("off")
fig.tight_layout()
out = Path(__file__).with_name("housecat6d_synthetic.png")
fig.savefig(out, dpi=80)
print(out)
