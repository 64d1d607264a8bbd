"""Remove a use-after-free at process exit from pythonfmu 0.7.0's Linux binary.

pythonfmu-export keeps its interpreter state in a namespace-scope
`std::shared_ptr<PyState> pyState` and, in an `__attribute__((destructor))` function
`onLibraryUnload`, calls `finalizePythonInterpreter()`, which does `pyState = nullptr`.
At process exit glibc runs the static destructors (`__cxa_atexit`, which destroy `pyState`
and free its control block) *before* the ELF destructors (`_dl_fini`), so `onLibraryUnload`
then decrements a reference count inside freed memory. valgrind shows it on every exit
("Invalid read of size 4 ... finalizePythonInterpreter ... block free'd in
__run_exit_handlers"); whenever the freed block has been reused it corrupts the heap and
the host aborts ("corrupted double-linked list"), a few percent of runs on CI.

The destructor is redundant on Linux: the static destructor of `pyState` already runs both at
exit and at `dlclose` (through `__cxa_finalize`, right after the ELF destructors). So the build
turns `onLibraryUnload` into a bare `ret`. Only this function's first jump is changed, and only
after checking that the bytes are exactly the expected `endbr64; jmp rel32`; any other binary
is refused with a message, never patched blindly. The Windows binary needs no change: there
`DllMain(DLL_PROCESS_DETACH)` runs before the DLL's static destructors.
"""

from __future__ import annotations

import struct
import zipfile
from pathlib import Path

UNLOAD_SYMBOL = b"_ZN12_GLOBAL__N_115onLibraryUnloadEv"  # (anonymous)::onLibraryUnload()
ENDBR64 = b"\xf3\x0f\x1e\xfa"
JMP_REL32, RET = 0xE9, 0xC3
LINUX_BINARY_DIR = "binaries/linux64/"


class ExitFixError(RuntimeError):
    """The pythonfmu binary is not the one this fix was written for."""


def _sections(elf: bytes) -> list[tuple[str, int, int, int, int, int]]:
    """(name, type, addr, offset, size, link) of every section of a little-endian ELF64 file."""
    if elf[:4] != b"\x7fELF" or elf[4] != 2 or elf[5] != 1:
        raise ExitFixError("not a little-endian 64-bit ELF file")
    shoff, = struct.unpack_from("<Q", elf, 0x28)
    shentsize, shnum, shstrndx = struct.unpack_from("<HHH", elf, 0x3A)
    raw = [struct.unpack_from("<IIQQQQIIQQ", elf, shoff + i * shentsize) for i in range(shnum)]
    names_offset = raw[shstrndx][4]

    def name(at: int) -> str:
        end = elf.index(b"\0", names_offset + at)
        return elf[names_offset + at:end].decode()

    return [(name(s[0]), s[1], s[3], s[4], s[5], s[6]) for s in raw]


def symbol_file_offset(elf: bytes, symbol: bytes) -> int:
    """File offset of a function symbol, looked up in the (unstripped) .symtab."""
    sections = _sections(elf)
    symtab = next((s for s in sections if s[0] == ".symtab"), None)
    if symtab is None:
        raise ExitFixError("the binary has no .symtab (stripped)")
    strtab_offset = sections[symtab[5]][3]
    for at in range(symtab[3], symtab[3] + symtab[4], 24):
        st_name, _info, _other, shndx, value, _size = struct.unpack_from("<IBBHQQ", elf, at)
        start = strtab_offset + st_name
        if elf[start:start + len(symbol) + 1] == symbol + b"\0":
            if not 0 < shndx < len(sections):
                raise ExitFixError(f"symbol {symbol.decode()} is not defined in a section")
            _, _, addr, offset, _, _ = sections[shndx]
            return value - addr + offset
    raise ExitFixError(f"symbol {symbol.decode()} not found")


def patch_library(elf: bytes) -> tuple[bytes, bool]:
    """Return (patched binary, whether it changed); already-patched binaries are unchanged."""
    at = symbol_file_offset(elf, UNLOAD_SYMBOL)
    if elf[at:at + 4] != ENDBR64 or elf[at + 4] not in (JMP_REL32, RET):
        raise ExitFixError(
            f"onLibraryUnload starts with {elf[at:at + 5].hex()}, not endbr64 + jmp"
        )
    if elf[at + 4] == RET:
        return elf, False
    return elf[:at + 4] + bytes([RET]) + elf[at + 5:], True


def patch_fmu(fmu: Path) -> list[str]:
    """Patch the Linux pythonfmu binary inside `fmu` in place; return the entries changed."""
    fmu = Path(fmu)
    with zipfile.ZipFile(fmu) as zf:
        entries = [(info, zf.read(info)) for info in zf.infolist()]
    changed = []
    rewritten = []
    for info, data in entries:
        if info.filename.startswith(LINUX_BINARY_DIR) and info.filename.endswith(".so"):
            try:
                data, did = patch_library(data)
            except ExitFixError as exc:
                raise ExitFixError(
                    f"{fmu.name}: {info.filename}: {exc}. This build step fixes pythonfmu "
                    "0.7.0's exit crash; pin pythonfmu==0.7.0 (pyproject.toml) or revisit "
                    "fmu_src/exit_fix.py for the installed version"
                ) from None
            if did:
                changed.append(info.filename)
        rewritten.append((info, data))
    if changed:
        tmp = fmu.with_name(fmu.name + ".exitfix")
        with zipfile.ZipFile(tmp, "w", zipfile.ZIP_DEFLATED) as out:
            for info, data in rewritten:
                out.writestr(info, data)
        tmp.replace(fmu)
    return changed
