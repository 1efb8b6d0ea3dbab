"""The optional extras as pyproject declares them, and what installing them does to OpenCV."""

from __future__ import annotations

import tomllib
from importlib import metadata

from tests.helpers import PROJECT_ROOT


def _project() -> dict:
    return tomllib.loads((PROJECT_ROOT / "pyproject.toml").read_text())["project"]


def test_models_extra_brings_the_model_packages_and_keeps_opencv_below_5():
    extra = {
        r.split(">")[0].split("<")[0].split("=")[0].strip(): r for r in _project()["optional-dependencies"]["models"]
    }
    assert {"timm", "gdown", "pyfacer"} <= set(extra)
    # pyfacer pulls opencv-python unpinned; held to the same range as our headless wheel, both resolve to
    # one version (both write the same cv2 package), and OpenCV 5 would drop the Haar cascades crop=face uses
    headless = next(r for r in _project()["dependencies"] if r.startswith("opencv-python-headless"))
    assert headless.endswith("<5") and extra["opencv-python"].endswith("<5")


def test_installed_opencv_wheels_agree_and_keep_the_cascades():
    import cv2

    versions = {}
    for dist in ("opencv-python", "opencv-python-headless"):
        try:
            versions[dist] = metadata.version(dist)
        except metadata.PackageNotFoundError:
            pass
    assert len(set(versions.values())) == 1, versions  # two different versions would mix files in one cv2 folder
    assert cv2.__version__ == next(iter(versions.values())).rsplit(".", 1)[0]
    assert (
        hasattr(cv2, "CascadeClassifier")
        and not cv2.CascadeClassifier(cv2.data.haarcascades + "haarcascade_frontalface_default.xml").empty()
    )
