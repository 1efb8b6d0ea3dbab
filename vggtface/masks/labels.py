"""Which face-parsing classes make up the face mask.

pyfacer's ``farl/celebm/448`` parser (CelebAMask-HQ labels) names its 19 classes, in order:
background, neck, face, cloth, rr, lr, rb, lb, re, le, nose, imouth, llip, ulip, hair, eyeg, hat,
earr, neck_l. The mask keeps face skin, both brows, the nose, the mouth and both lips; it drops
background, neck, cloth, ears, eyes, hair, glasses (the reference keeps glasses, which then get
fused into the face), hat and earrings.

The occluder mask sums the classes that may hide the template's surface or that a parser may
call its border (:data:`OCCLUDER_LABELS`): the solve's silhouette counts them as inside the face,
so a fringe, a hat, glasses or an ear does not pull the mesh in.
"""

from __future__ import annotations

from typing import Sequence

KEEP_LABELS: frozenset[str] = frozenset({"face", "rb", "lb", "nose", "imouth", "llip", "ulip"})
"""CelebAMask-HQ class names (pyfacer spelling) counted as face."""

OCCLUDER_LABELS: frozenset[str] = frozenset({"hair", "hat", "eyeg", "lr", "rr", "earr", "neck", "neck_l"})
"""CelebAMask-HQ class names that may lie over the face or border it (hair, hat, glasses, ears, earrings, neck)."""

CELEBM_LABELS: tuple[str, ...] = (
    "background", "neck", "face", "cloth", "rr", "lr", "rb", "lb", "re", "le", "nose",
    "imouth", "llip", "ulip", "hair", "eyeg", "hat", "earr", "neck_l",
)


def keep_indices(label_names: Sequence[str], kept: frozenset[str] = KEEP_LABELS) -> list[int]:
    """Indices of the ``kept`` classes (default: the face's) in a parser's ``label_names``; errors if none is known."""
    idx = [i for i, n in enumerate(label_names) if n in kept]
    if not idx:
        raise ValueError(f"none of the classes {sorted(kept)} among the parser's labels {list(label_names)}")
    return idx
