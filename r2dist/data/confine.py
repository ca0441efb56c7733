"""Paths named by data files stay inside their dataset root, and images are images.

A dataset row (or a nuScenes table) names its image by a relative path; a
hostile or broken one (``../../etc/passwd``, an absolute path, a symlink out of
the root) would make the loader read, the CoT builder copy and send, and the
converter copy a file that is no image of the dataset. Every image is also
opened and verified before training starts, so a truncated file, a non-image
or a decompression bomb fails at load with its row, not later in a worker.
"""

from __future__ import annotations

from pathlib import Path, PurePosixPath, PureWindowsPath

from PIL import Image

IMAGE_FORMATS = ("PNG", "JPEG")
MAX_IMAGE_PIXELS = 4096 * 4096  # nuScenes' CAM_FRONT is 1600 x 900; a bomb is far beyond


class PathEscape(ValueError):
    """A path that would leave its root; the message says how."""


def relative_problem(name: str) -> str | None:
    """Why ``name`` is not a plain relative path below a root, or None if it is."""
    if not name or "\x00" in name:
        return "an empty path or one with a NUL byte"
    if PurePosixPath(name).is_absolute() or PureWindowsPath(name).is_absolute() or "\\" in name:
        return "an absolute path (or one with backslashes); expected a path relative to the root"
    if ".." in PurePosixPath(name).parts:
        return "a path with '..'; expected a path below the root"
    return None


def inside(root: Path, name: str) -> Path:
    """``root / name``, if it is below ``root`` with every symlink resolved; else PathEscape."""
    problem = relative_problem(name)
    if problem:
        raise PathEscape(f"{name!r} is {problem}")
    path = root / name
    real, real_root = path.resolve(), root.resolve()
    if not real.is_relative_to(real_root):
        raise PathEscape(f"{name!r} leads out of {real_root} (to {real}, through a symbolic link)")
    return path


def image_problem(path: Path) -> str | None:
    """Why the file at ``path`` is not a usable image, or None: format, size, pixel limit,
    and a complete file (PNG chunks and checksums, JPEG end marker), without decoding it."""
    try:
        with Image.open(path, formats=IMAGE_FORMATS) as im:
            width, height = im.size
            if width * height > MAX_IMAGE_PIXELS:
                return f"{width} x {height} pixels, over the limit of {MAX_IMAGE_PIXELS}"
            fmt = im.format
            im.verify()
    except Image.DecompressionBombError:
        return f"over the limit of {MAX_IMAGE_PIXELS} pixels (a decompression bomb?)"
    except (OSError, SyntaxError, ValueError) as exc:
        return f"not a readable {' or '.join(IMAGE_FORMATS)} image ({exc})"
    if width < 1 or height < 1:
        return f"an empty image ({width} x {height})"
    if fmt == "JPEG" and not _ends_with(path, b"\xff\xd9"):
        return "a truncated JPEG (no end-of-image marker)"
    return None


def _ends_with(path: Path, tail: bytes) -> bool:
    with path.open("rb") as fh:
        fh.seek(0, 2)
        size = fh.tell()
        fh.seek(max(0, size - 64))
        return fh.read().rstrip(b"\x00").endswith(tail)
