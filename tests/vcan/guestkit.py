"""Host-side helpers for tests/vcan/run.sh: unpack the kernel image and order the guest's modules.

Standard library only (it runs before anything is known about the guest)::

    python guestkit.py vmlinux BZIMAGE OUT       # decompressed ELF vmlinux for QEMU's PVH boot
    python guestkit.py modules MODDIR OUT NAME…  # copy NAME and its dependencies to OUT, write OUT/order

The module order is a depth-first topological sort of the modules' own ``depends=`` entries (dependencies
first), so it follows the kernel version instead of a hand-written list.
"""

from __future__ import annotations

import gzip
import lzma
import re
import subprocess
import sys
import zlib
from pathlib import Path

ELF_MAGIC = b"\x7fELF"
#: Payload magic numbers of the compressions a bzImage may carry, tried in this order.
MAGICS: tuple[tuple[str, bytes], ...] = (
    ("zstd", b"\x28\xb5\x2f\xfd"),
    ("xz", b"\xfd7zXZ\x00"),
    ("gzip", b"\x1f\x8b\x08"),
)
#: A .modinfo string: NUL-separated "key=value" entries.
DEPENDS = re.compile(rb"(?:^|\x00)depends=([^\x00]*)\x00")


def _decompress(kind: str, data: bytes) -> bytes:
    """Decompress one stream, ignoring trailing bytes (the bzImage continues after the payload)."""
    if kind == "xz":
        return lzma.LZMADecompressor(format=lzma.FORMAT_XZ).decompress(data)
    if kind == "gzip":
        return zlib.decompressobj(16 + zlib.MAX_WBITS).decompress(data)
    return subprocess.run(["zstd", "-dcq"], input=data, capture_output=True, check=False).stdout


def extract_vmlinux(bzimage: Path, out: Path) -> str:
    """Find the compressed kernel inside ``bzimage`` and write the ELF image to ``out``.

    Returns the compression that was found. Raises ``SystemExit`` naming the file when none decompresses to ELF.
    """
    data = bzimage.read_bytes()
    for kind, magic in MAGICS:
        start = data.find(magic)
        while start >= 0:
            try:
                elf = _decompress(kind, data[start:])
            except (lzma.LZMAError, zlib.error, OSError, EOFError):
                elf = b""
            if elf.startswith(ELF_MAGIC):
                out.write_bytes(elf)
                return kind
            start = data.find(magic, start + 1)
    raise SystemExit(f"{bzimage}: no gzip/xz/zstd payload that decompresses to an ELF vmlinux")


def _norm(name: str) -> str:
    """Module name as the kernel sees it: file stem without .ko[.xz|.zst|.gz], '-' and '_' equivalent."""
    base = name.rsplit("/", 1)[-1].split(".ko", 1)[0]
    return base.replace("-", "_")


def _read_module(path: Path) -> bytes:
    """A module's ELF bytes, decompressed if the package ships .ko.xz / .ko.gz / .ko.zst."""
    data = path.read_bytes()
    if path.name.endswith(".xz"):
        return lzma.decompress(data)
    if path.name.endswith(".gz"):
        return gzip.decompress(data)
    if path.name.endswith(".zst"):
        return subprocess.run(["zstd", "-dcq"], input=data, capture_output=True, check=True).stdout
    return data


def _depends(elf: bytes) -> list[str]:
    """The ``depends=`` entry of a module's .modinfo section (comma-separated module names)."""
    found = DEPENDS.search(elf)
    if found is None:
        return []
    return [_norm(d) for d in found.group(1).decode().split(",") if d]


def order_modules(moddir: Path, wanted: list[str]) -> list[tuple[str, bytes]]:
    """``wanted`` and their dependencies as (name, ELF bytes), each after everything it needs.

    The package ships no ``modules.dep`` (depmod runs at install time), so dependencies come from each module's
    ``.modinfo``. Names built into the kernel (``modules.builtin``) are skipped; unknown names raise ``SystemExit``.
    """
    files = {_norm(p.name): p for p in (moddir / "kernel").rglob("*.ko*")}
    builtin_file = moddir / "modules.builtin"
    builtin = {_norm(p) for p in builtin_file.read_text().split()} if builtin_file.exists() else set()
    order: list[tuple[str, bytes]] = []
    seen: set[str] = set()

    def visit(name: str) -> None:
        if name in seen:
            return
        seen.add(name)
        if name not in files:
            if name in builtin:
                return
            raise SystemExit(f"{moddir}: no module {name!r} (and not built in)")
        elf = _read_module(files[name])
        for need in _depends(elf):
            visit(need)
        order.append((name, elf))

    for name in wanted:
        visit(_norm(name))
    return order


def copy_modules(moddir: Path, out: Path, wanted: list[str]) -> list[str]:
    """Write the ordered modules to ``out`` uncompressed (busybox insmod reads plain .ko) and list them in ``out/order``."""
    out.mkdir(parents=True, exist_ok=True)
    names: list[str] = []
    for name, elf in order_modules(moddir, wanted):
        (out / f"{name}.ko").write_bytes(elf)
        names.append(f"{name}.ko")
    (out / "order").write_text("\n".join(names) + "\n")
    return names


def main(argv: list[str]) -> int:
    """Command-line entry: ``vmlinux BZIMAGE OUT`` or ``modules MODDIR OUT NAME…``."""
    if len(argv) == 3 and argv[0] == "vmlinux":
        kind = extract_vmlinux(Path(argv[1]), Path(argv[2]))
        print(f"vmlinux: {kind} payload of {argv[1]} -> {argv[2]}")
        return 0
    if len(argv) >= 4 and argv[0] == "modules":
        names = copy_modules(Path(argv[1]), Path(argv[2]), argv[3:])
        print("modules: " + " ".join(n.removesuffix(".ko") for n in names))
        return 0
    print(__doc__, file=sys.stderr)
    return 2


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
