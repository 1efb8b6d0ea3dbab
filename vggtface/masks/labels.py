"""Which face-parsing classes make up the face mask.

pyfacer's ``farl/celebm/448`` parser (CelebAMask-HQ labels) names its 19 classes, in order:
background, neck, face, cloth, rr, lr, rb, lb, re, le, nose, imouth, llip, ulip, hair, eyeg, hat,
earr, neck_l. The mask keeps face skin, both brows, the nose, the mouth and both lips; it drops
background, neck, cloth, ears, eyes, hair, glasses (the reference keeps glasses, which then get
fused into the face), hat and earrings.
"""

from __future__ import annotations

from typing import Sequence

KEEP_LABELS: frozenset[str] = frozenset({"face", "rb", "lb", "nose", "imouth", "llip", "ulip"})
"""CelebAMask-HQ class names (pyfacer spelling) counted as face."""

CELEBM_LABELS: tuple[str, ...] = (
    "background", "neck", "face", "cloth", "rr", "lr", "rb", "lb", "re", "le", "nose",
    "imouth", "llip", "ulip", "hair", "eyeg", "hat", "earr", "neck_l",
)


def keep_indices(label_names: Sequence[str]) -> list[int]:
    """Indices of the kept classes in a parser's ``label_names``; errors if none is known."""
    idx = [i for i, n in enumerate(label_names) if n in KEEP_LABELS]
    if not idx:
        raise ValueError(f"no face classes among the parser's labels {list(label_names)}")
    return idx
