"""template=flame-face: the FLAME face-region template of the reference (1372 vertices).

Files: a PLY (vertices, triangles) and a per-vertex UV array ``<stem>_uvs.npy`` beside it
(Pixel3DMM's UV layout; the official VGGTFace asset format), optionally a regions JSON
(name -> vertex index list, as ../shared/data/flame_face/flame_face_regions.json). The reference
ships its regions as a pickle; pickles are never loaded here, regions are derived from the
template's boundary loops instead.

Where the files come from, first match wins:

1. the ``path`` parameter (a PLY file, or a directory holding one);
2. the ``VGGTFACE_TEMPLATE`` environment variable (same meaning: a PLY file with its
   ``<stem>_uvs.npy`` beside it, or a directory holding ``flame_template.ply`` +
   ``flame_template_uvs.npy`` and optionally ``flame_face_regions.json``);
3. a cached, sha256-verified download of ``assets/flame_template.ply`` and
   ``assets/flame_template_uvs.npy`` from github.com/grignarder/vggtface at a pinned commit,
   into ``cache_dir`` (default ``$VGGTFACE_CACHE`` or ``~/.cache/vggtface``).

Units are those of the asset file (the official one is not in metres: its eye centres are
0.21 units apart, about 3.4 times a human face; use ``scale`` for metric output).
"""

from __future__ import annotations

import hashlib
import os
from pathlib import Path

import numpy as np
from pydantic import Field

from vggtface.identity import file_sha256
from vggtface.errors import UserError
from vggtface.plugin import Inputs, Params, Plugin, Result
from vggtface.user_cache import cached_build

from . import build as _build, download as _dl

ENV_VAR = "VGGTFACE_TEMPLATE"
PLY_NAMES = ("flame_template.ply", "flame_face_template.ply")
REGION_NAMES = ("{stem}_regions.json", "flame_face_regions.json", "regions.json")
BUILD_CODE = ("flame_face.py", "build.py", "subdivide.py", "regions.py")
"""The modules that make a built template: the user cache of built templates is keyed by
their bytes (with the template files' checksums and the shaping params), so an edit to any of
them builds again."""


def _build_code_identity() -> str:
    digest = hashlib.sha256()
    for name in BUILD_CODE:
        digest.update((Path(__file__).parent / name).read_bytes())
    return "sha256:" + digest.hexdigest()


class FlameFaceParams(Params):
    path: str | None = Field(
        default=None,
        description="template PLY (with <stem>_uvs.npy beside it) or a directory holding one; default: "
            "$VGGTFACE_TEMPLATE, then the cached official download",
    )
    uvs: str | None = Field(
        default=None, description="per-vertex UV .npy [N,2] (default: <ply stem>_uvs.npy beside the PLY)"
    )
    regions: str | None = Field(
        default=None,
        description="regions JSON (name -> vertex indices); default: a *regions.json beside the PLY if any, else "
            "derived; 'derived' forces derivation",
    )
    subdivision: int = Field(
        default=1, ge=0, le=4, description="midpoint subdivision passes (1: 1372 -> 5346 vertices, as the reference)"
    )
    region_rings: int = Field(
        default=0,
        ge=0,
        le=20,
        description="derived regions: edge rings (of the base mesh) grown around each boundary loop",
    )
    scale: float = Field(default=1.0, gt=0, description="factor applied to the vertex positions")
    cache_dir: str | None = Field(
        default=None, description="download cache (default $VGGTFACE_CACHE or ~/.cache/vggtface)"
    )
    download: bool = Field(default=True, description="download the official assets when no local template is given")
    base_url: str = Field(
        default=_dl.BASE_URL, description="where the official assets are downloaded from (pinned commit)"
    )
    build_cache: bool = Field(
        default=True,
        description="reuse the built template (subdivision, regions) from the user cache ($VGGTFACE_CACHE or the "
            "platform's), keyed by the files' contents",
    )


class _Files:
    def __init__(
        self, ply: Path, uvs: Path, regions: Path | None, origin: str, known_sha: dict[str, str] | None = None
    ):
        self.ply, self.uvs, self.regions, self.origin = ply, uvs, regions, origin
        self.known_sha = known_sha or {}


def _ply_in_dir(d: Path, what: str) -> Path:
    for name in PLY_NAMES:
        if (d / name).is_file():
            return d / name
    plys = sorted(d.glob("*.ply"))
    if len(plys) == 1:
        return plys[0]
    found = "none" if not plys else ", ".join(p.name for p in plys)
    raise UserError(
        f"The template directory {d} ({what}) must hold flame_template.ply or exactly one .ply file (found {found})."
    )


def _local_files(target: str, what: str, params: FlameFaceParams) -> _Files:
    p = Path(os.path.expanduser(target))
    if p.is_dir():
        ply = _ply_in_dir(p, what)
    elif p.is_file():
        ply = p
    else:
        raise UserError(
            f"The template {what} {p} does not exist; give a PLY file or a directory holding flame_template.ply and "
            "flame_template_uvs.npy."
        )
    uvs = Path(params.uvs) if params.uvs else ply.with_name(f"{ply.stem}_uvs.npy")
    if not uvs.is_file():
        raise UserError(
            f"The template UV file {uvs} does not exist; put <stem>_uvs.npy beside {ply.name} or set template.uvs."
        )
    return _Files(ply, uvs, _regions_file(params, ply), what)


def _regions_file(params: FlameFaceParams, ply: Path | None) -> Path | None:
    if params.regions == "derived":
        return None
    if params.regions:
        r = Path(os.path.expanduser(params.regions))
        if not r.is_file():
            raise UserError(
                f"The template regions file {r} (template.regions) does not exist; give a JSON file or 'derived'."
            )
        return r
    if ply is None:
        return None
    for pattern in REGION_NAMES:
        cand = ply.with_name(pattern.format(stem=ply.stem))
        if cand.is_file():
            return cand
    return None


def resolve_files(params: FlameFaceParams, *, fetch: bool) -> _Files:
    """Find the template files (see the module docstring). With ``fetch=False`` a missing
    download is not started: the cache paths and the pinned checksums are returned instead."""
    if params.path:
        return _local_files(params.path, "template.path", params)
    env = os.environ.get(ENV_VAR)
    if env:
        return _local_files(env, f"${ENV_VAR}", params)
    if not params.download:
        raise UserError(
            f"No FLAME face template given: set template.path or ${ENV_VAR} to flame_template.ply (with "
            "flame_template_uvs.npy beside it), or allow template.download."
        )
    root = Path(params.cache_dir) if params.cache_dir else _dl.default_cache_dir()
    if fetch:
        paths = _dl.fetch_assets(root, params.base_url)  # UserError naming the URL and $VGGTFACE_TEMPLATE
    else:
        paths = {name: root / name for name in _dl.ASSETS}
    ply, uvs = paths["flame_template.ply"], paths["flame_template_uvs.npy"]
    return _Files(ply, uvs, _regions_file(params, None), "download", known_sha=dict(_dl.ASSETS))


def load_ply(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """(vertices [N,3] f8, faces [F,3] i8) of a triangle PLY, vertex order as in the file."""
    import trimesh

    try:
        mesh = trimesh.load(str(path), process=False, force="mesh")
    except Exception as exc:  # trimesh raises many types on bad files
        raise UserError(f"The template PLY {path} could not be read ({exc}).") from None
    v = np.asarray(mesh.vertices, dtype=np.float64)
    f = np.asarray(mesh.faces, dtype=np.int64)
    if v.ndim != 2 or len(v) == 0 or f.ndim != 2 or f.shape[1] != 3 or len(f) == 0:
        raise UserError(f"The template PLY {path} holds no triangle mesh.")
    return v, f


def load_uvs(path: Path, n: int) -> np.ndarray:
    """Per-vertex UVs [n,2] from a .npy (no pickles)."""
    try:
        uv = np.load(path, allow_pickle=False)
    except (OSError, ValueError) as exc:
        raise UserError(f"The template UV file {path} could not be read as a plain .npy array ({exc}).") from None
    if uv.shape != (n, 2):
        raise UserError(
            f"The template UV file {path} has shape {list(uv.shape)}, expected [{n}, 2] (one UV per PLY vertex)."
        )
    return np.asarray(uv, dtype=np.float64)


def _missing_download(files: _Files) -> list[str]:
    """Names of the pinned download's files not yet in the cache (none for local files)."""
    if files.origin != "download":
        return []
    return [Path(p).name for p in (files.ply, files.uvs) if p is not None and not Path(p).is_file()]


def _reachable(url: str, timeout: float = 1.0) -> bool:
    """A quick TCP probe of ``url``'s host (``file://`` URLs: the folder exists)."""
    import socket
    from urllib.parse import urlsplit

    parts = urlsplit(url)
    if parts.scheme == "file":
        return Path(parts.path).exists()
    try:
        with socket.create_connection(
            (parts.hostname or "", parts.port or (443 if parts.scheme == "https" else 80)), timeout=timeout
        ):
            return True
    except OSError:
        return False


class FlameFaceTemplate(Plugin):
    stage = "template"
    name = "flame-face"
    version = "1"
    Params = FlameFaceParams
    # where the files are found; their contents enter the fingerprint (resources), so template.path
    # and $VGGTFACE_TEMPLATE naming the same files give the same fingerprint
    location_params = ("path", "uvs", "regions", "cache_dir", "download", "base_url", "build_cache")
    summary = "FLAME face-region template (official VGGTFace PLY + UVs), midpoint-subdivided, with named regions"
    licence = "derived from the FLAME model (FLAME licence, flame.is.tue.mpg.de); files from the VGGTFace repository"

    def availability(self, params: FlameFaceParams) -> str | None:
        try:
            files = resolve_files(params, fetch=False)  # a missing download is fetched on first run
        except UserError as exc:
            return str(exc)
        missing = _missing_download(files)
        if missing and not _reachable(params.base_url):
            return (
                f"the template files {', '.join(missing)} are not cached and "
                f"{params.base_url.split('/')[2] if '://' in params.base_url else params.base_url} "
                f"cannot be reached (no network?).\nTo fix: set template.path or ${ENV_VAR} to flame_template.ply "
                f"(flame_template_uvs.npy beside it), or run once with network access."
            )
        return None

    def notice(self, params: FlameFaceParams) -> str | None:
        """``template files not cached; will download ...`` before the first download."""
        try:
            missing = _missing_download(resolve_files(params, fetch=False))
        except UserError:
            return None
        return (
            f"template files not cached; will download {', '.join(missing)} from {params.base_url} on first use"
            if missing
            else None
        )

    def resources(self, params: FlameFaceParams) -> dict[str, str]:
        files = resolve_files(params, fetch=False)
        out: dict[str, str] = {}
        for key, path in (("ply", files.ply), ("uvs", files.uvs), ("regions", files.regions)):
            if path is None:
                continue
            if Path(path).name in files.known_sha:
                out[key] = "sha256:" + files.known_sha[Path(path).name]
            else:
                out[key] = "sha256:" + file_sha256(path)
        return out

    def run(self, inputs: Inputs, params: FlameFaceParams) -> Result:
        files = resolve_files(params, fetch=True)
        where = {
            "source": files.origin,
            "ply": str(files.ply),
            "uvs_file": str(files.uvs),
            "units": "template file units x scale",
        }

        def build() -> Result:
            v, f = load_ply(files.ply)
            uv = load_uvs(files.uvs, len(v))
            return _build.build_template(
                v * params.scale,
                f,
                uv,
                subdivision=params.subdivision,
                region_rings=params.region_rings,
                regions_json=files.regions,
            )

        if not params.build_cache:
            result, reused = build(), False
        else:  # keyed by the files' contents and the params that shape the result, not by where the files are
            skip = set(self.location_params)
            identity = {
                "plugin": self.name,
                "version": self.version,
                "code": _build_code_identity(),
                "files": self.resources(params),
                "params": {k: v for k, v in params.model_dump(mode="json").items() if k not in skip},
            }
            result, reused, _ = cached_build("templates", identity, build)
        result.attrs.update(where, build_cache="reused" if reused else ("built" if params.build_cache else "off"))
        return result
