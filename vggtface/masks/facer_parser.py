"""Adapter to pyfacer's face detector + face parser, giving one soft face mask per view.

For each image: RetinaFace (mobilenet) finds faces, FaRL ``celebm/448`` parses them; the mask is
the softmax probability summed over the kept classes (see :mod:`.labels`) of the
highest-scoring face, divided by its maximum over the image (as the reference's loader does), so
it lies in [0, 1]. An image without a face gets an all-zero mask and is reported. The same parse
gives the occluder mask: the probability summed over the classes that may hide the face or border
it (:data:`.labels.OCCLUDER_LABELS`), not normalised.
"""

from __future__ import annotations

import importlib.util
import inspect
import os
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from vggtface.errors import UserError
from vggtface.plugin import WeightFile

from .labels import KEEP_LABELS, OCCLUDER_LABELS, keep_indices

DETECTOR_NAME = "retinaface/mobilenet"
PARSER_NAME = "farl/celebm/448"
DETECTOR_FILE = "mobilenet0.25_Final.pth"
PARSER_FILE = "face_parsing.farl.celebm.main_ema_181500_jit.pt"
DETECTOR_URL = "https://github.com/elliottzheng/face-detection/releases/download/0.0.1/" + DETECTOR_FILE
PARSER_URL = "https://github.com/FacePerceiver/facer/releases/download/models-v1/" + PARSER_FILE

DETECTOR_BYTES = 1_700_000
"""About 1.7 MB (RetinaFace mobilenet0.25; approximate, not verified here)."""
PARSER_BYTES = 617_000_000
"""About 617 MB (the FaRL celebm/448 TorchScript file, as a third party reports it; not verified here)."""

LICENCE = (
    "pyfacer code MIT; RetinaFace mobilenet0.25 weights MIT (Pytorch_Retinaface); FaRL celebm/448 parser "
    "weights trained on CelebAMask-HQ, whose terms allow non-commercial research and education only"
)

INSTALL = (
    "To fix: `pip install pyfacer` and run once online, or put {files} into {hub} (URLs: README, "
    "'Models, weights'; or set uv.facer_detector_weights / uv.facer_parser_weights), or use uv.mask=none."
)
"""The one line of what to do that follows each availability sentence (the URLs: README)."""


def torch_hub_checkpoints() -> Path:
    """Where torch.hub (and so pyfacer) caches downloaded weights, without importing torch."""
    if os.environ.get("TORCH_HOME"):
        root = Path(os.environ["TORCH_HOME"])
    else:
        root = Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "torch"
    return root / "hub" / "checkpoints"


def weight_files(detector: str = "", parser: str = "") -> tuple[Path, Path]:
    hub = torch_hub_checkpoints()
    return (Path(detector).expanduser() if detector else hub / DETECTOR_FILE,
            Path(parser).expanduser() if parser else hub / PARSER_FILE)


def declared_files(detector: str = "", parser: str = "") -> list[WeightFile]:
    """The two model files where pyfacer looks for them (torch.hub's checkpoints folder), for those
    of the two that no parameter names; optional: without them the uv plugins use the fallback mask."""
    hub = torch_hub_checkpoints()
    unused = "" if importlib.util.find_spec("facer") else "pyfacer is not installed (pip install 'vggtface[models]')"
    files = []
    if not detector:
        files.append(WeightFile(
            name="facer-detector", group="facer", purpose="RetinaFace face detector (pyfacer, uv.mask=facer)",
            licence="MIT (Pytorch_Retinaface)", path=hub / DETECTOR_FILE, url=DETECTOR_URL, size=DETECTOR_BYTES,
            optional=True, unused=unused, local_param="uv.facer_detector_weights"))
    if not parser:
        files.append(WeightFile(
            name="facer-parser", group="facer", purpose="FaRL face parser (pyfacer, uv.mask=facer)",
            licence="trained on CelebAMask-HQ: non-commercial research and education only", path=hub / PARSER_FILE,
            url=PARSER_URL, size=PARSER_BYTES, optional=True, unused=unused, local_param="uv.facer_parser_weights"))
    return files


def unusable(detector: str = "", parser: str = "") -> str | None:
    """Why mask=facer cannot run here and the uv plugins fall back (a clause: ``pyfacer is not
    installed``, ``its model file X is not in DIR``), or None. Files named by a parameter are
    not counted: their absence is an error (:func:`named_files_missing`)."""
    if importlib.util.find_spec("facer") is None:
        return "pyfacer is not installed"
    paths = zip(weight_files(detector, parser), (detector, parser))
    missing = [p for p, named in paths if not named and not p.is_file()]
    if missing:
        return f"its model file(s) {' and '.join(p.name for p in missing)} are not in {missing[0].parent}"
    return None


def named_files_missing(detector: str = "", parser: str = "") -> str | None:
    """One sentence when a weights file named by uv.facer_detector_weights / uv.facer_parser_weights does not exist."""
    for path, name, param in zip(weight_files(detector, parser), (detector, parser), ("detector", "parser")):
        if name and not path.is_file():
            return (f"the face {param} weights file {path} does not exist: fix uv.facer_{param}_weights "
                    "or leave it empty.")
    return None


def availability(detector: str = "", parser: str = "") -> str | None:
    """Why mask=facer cannot run here (one sentence with the fix), or None."""
    hub = torch_hub_checkpoints()
    if importlib.util.find_spec("facer") is None:
        return "mask=facer needs the pyfacer package, which is not installed.\n" + INSTALL.format(
            hub=hub, files=f"{DETECTOR_FILE} and {PARSER_FILE}"
        )
    missing = [p for p in weight_files(detector, parser) if not p.is_file()]
    if missing:
        return f"mask=facer is missing the model file(s) {', '.join(map(str, missing))}.\n" + INSTALL.format(
            hub=hub, files=" and ".join(p.name for p in missing)
        )
    return None


def best_face_per_image(image_ids: np.ndarray, scores: np.ndarray, n_images: int) -> list[int | None]:
    """Index (into the detected faces) of the highest-scoring face of each image, None without a face."""
    best: list[int | None] = [None] * n_images
    for f, (img, score) in enumerate(zip(np.asarray(image_ids).tolist(), np.asarray(scores).tolist())):
        b = best[int(img)]
        if b is None or score > float(np.asarray(scores)[b]):
            best[int(img)] = f
    return best


def kept_probabilities(logits: Any, label_names: Sequence[str], *kept_sets: frozenset[str]) -> list[Any]:
    """For each set of classes (default: the face's), the sum of their softmax probabilities: logits
    [F,C,H,W] -> one [F,H,W] per set (torch); the softmax is taken once."""
    probs = logits.float().softmax(dim=1)
    return [probs[:, keep_indices(label_names, kept)].sum(dim=1) for kept in (kept_sets or (KEEP_LABELS,))]


def normalise_by_max(mask: np.ndarray) -> np.ndarray:
    """Divide a mask [H,W] by its maximum (left at zero when it is all zero); float32 in [0, 1]."""
    m = float(mask.max()) if mask.size else 0.0
    out = mask / m if m > 0 else mask
    return np.clip(out, 0.0, 1.0).astype(np.float32)


class FacerMasker:
    """Loaded pyfacer detector + parser on one device."""

    def __init__(self, device: str, detector_weights: str = "", parser_weights: str = "", bbox_scale: float = 1.25):
        why = availability(detector_weights, parser_weights)
        if why:
            raise UserError(why)
        try:
            import facer
        except Exception as exc:
            raise UserError(
                f"Importing pyfacer failed ({type(exc).__name__}: {exc}); reinstall it with `pip install pyfacer`."
            ) from None
        det_path, par_path = weight_files(detector_weights, parser_weights)
        try:
            self.detector = facer.face_detector(DETECTOR_NAME, device=device, model_path=str(det_path))
            self.parser = facer.face_parser(PARSER_NAME, device=device, model_path=str(par_path))
        except Exception as exc:
            raise UserError(
                f"Loading pyfacer's models ({det_path}, {par_path}) failed ({type(exc).__name__}: {exc}); "
                "download them again or use uv.mask=none."
            ) from None
        self.device = device
        self.bbox_scale = bbox_scale
        try:
            self._scale_kw = "bbox_scale_factor" in inspect.signature(self.parser.forward).parameters
        except (TypeError, ValueError):
            self._scale_kw = False

    def masks(self, images: np.ndarray, batch_size: int = 4) -> tuple[np.ndarray, np.ndarray, list[bool]]:
        """Soft face masks [V,H,W] and occluder masks [V,H,W] (float32 in [0,1]) for RGB uint8 images
        [V,H,W,3], and whether a face was found."""
        import torch

        out = np.zeros(images.shape[:3], dtype=np.float32)
        occluder = np.zeros(images.shape[:3], dtype=np.float32)
        found = [False] * len(images)
        for start in range(0, len(images), batch_size):
            chunk = np.ascontiguousarray(images[start : start + batch_size])
            x = torch.from_numpy(chunk).permute(0, 3, 1, 2).contiguous().to(self.device)  # uint8 b,3,h,w
            with torch.inference_mode():
                faces = self.detector(x)
                ids = faces.get("image_ids") if isinstance(faces, dict) else None
                if ids is None or len(ids) == 0:
                    continue
                best = best_face_per_image(ids.cpu().numpy(), faces["scores"].float().cpu().numpy(), len(chunk))
                keep = [b for b in best if b is not None]
                sel = torch.as_tensor(keep, dtype=torch.long, device=ids.device)
                one = {
                    k: (v[sel] if torch.is_tensor(v) and v.shape[:1] == ids.shape[:1] else v) for k, v in faces.items()
                }
                kw = {"bbox_scale_factor": self.bbox_scale} if self._scale_kw else {}
                parsed = self.parser(x, one, **kw)
                logits, names = parsed["seg"]["logits"], parsed["seg"]["label_names"]
                prob, cover = (t.cpu().numpy() for t in kept_probabilities(logits, names, KEEP_LABELS, OCCLUDER_LABELS))
                img_ids = one["image_ids"].cpu().numpy().astype(int)
            for p, c, i in zip(prob, cover, img_ids):
                out[start + i] = normalise_by_max(p)
                occluder[start + i] = np.clip(c, 0.0, 1.0)
                found[start + i] = True
        return out, occluder, found
