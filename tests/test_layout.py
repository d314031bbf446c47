"""The dependency rule of the layout: p2t_torch imports no dm_control, Lightning, OpenCV or torchvision;
models imports p2t_torch and torch/torchvision, never envs or train."""

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _loaded_after(statement: str, banned: list[str]) -> list[str]:
    script = (f"import sys, pkgutil, importlib\nsys.path.insert(0, {str(ROOT)!r})\n{statement}\n"
              f"print(','.join(sorted(m for m in {banned!r} if m in sys.modules)))")
    result = subprocess.run([sys.executable, "-c", script], check=True, capture_output=True, text=True)
    return [name for name in result.stdout.strip().split(",") if name]


def test_the_core_imports_only_torch_numpy_scipy_cvxpy():
    every_module = ("import p2t_torch\n"
                    "for info in pkgutil.walk_packages(p2t_torch.__path__, 'p2t_torch.'):\n"
                    "    importlib.import_module(info.name)")
    assert _loaded_after(every_module, ["dm_control", "mujoco", "pytorch_lightning", "lightning", "cv2",
                                        "torchvision", "envs", "models", "train"]) == []


def test_models_never_import_envs_or_train():
    every_module = ("import models\n"
                    "for info in pkgutil.walk_packages(models.__path__, 'models.'):\n"
                    "    importlib.import_module(info.name)")
    assert _loaded_after(every_module, ["envs", "train", "dm_control", "mujoco", "cv2", "pytorch_lightning"]) == []
