"""The shipped LPAC models, by name, each with the SHA-256 of its file (robot_node/models/README.md).

``--model`` (scripts) and ``model_path`` (robot_node) take a variant name or a checkpoint path; no
value means the default variant.  A shipped file is checked against its SHA-256 before use, so a
corrupted copy or a Git LFS pointer gives one clear error instead of another model's results.
"""
from __future__ import annotations

import hashlib
from dataclasses import dataclass
from pathlib import Path

MODELS_DIR = Path(__file__).resolve().parent / "models"


@dataclass(frozen=True)
class ModelVariant:
    file: str          # under robot_node/models/
    sha256: str
    config: str        # the config overlay it runs under, relative to the repo ('' = the defaults)

    @property
    def path(self) -> Path:
        return MODELS_DIR / self.file


MODEL_VARIANTS = {
    # the paper's perception (4 channels: 256 m at 8 m/px), stage 8 of the model card
    "paper": ModelVariant("lpac_cpu.pt", "f189ca929f8086dd4fdfb72dc2dd9c4acb4ab2fa872fee028ca3c3e32e83c89c", ""),
}
DEFAULT_VARIANT = "paper"


class ModelFileError(ValueError):
    """A model choice that names no file, or a shipped file whose bytes are not the shipped ones."""


def sha256_file(path: str | Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def resolve_model(choice: str | Path | None = None) -> Path:
    """A variant name, a checkpoint path, or None / '' (the default variant) -> the checkpoint file.

    Variant names win over a file of the same name in the working directory."""
    name = DEFAULT_VARIANT if choice in (None, "") else str(choice)
    variant = MODEL_VARIANTS.get(name)
    if variant is None:
        path = Path(name)
        if not path.is_file():
            raise ModelFileError(f"LPAC model file '{name}' does not exist, and no shipped variant has "
                                 f"that name ({', '.join(MODEL_VARIANTS)})")
        return path
    if not variant.path.is_file():
        raise ModelFileError(f"model {name!r}: {variant.path} is missing")
    digest = sha256_file(variant.path)
    if digest != variant.sha256:
        raise ModelFileError(f"model {name!r}: {variant.path} has SHA-256 {digest[:16]}..., not the shipped "
                             f"{variant.sha256[:16]}... (a corrupted copy, or a Git LFS pointer?)")
    return variant.path
