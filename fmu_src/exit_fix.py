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

The destructor is redundant on Linux: the static destructor of `pyState` does the same work,
at exit and (were the library ever unloaded) at `dlclose`, through `__cxa_finalize` from the
library's last ELF destructor. In practice the library is never unloaded: it defines
`STB_GNU_UNIQUE` symbols (libstdc++'s <regex>), which makes glibc mark it NODELETE. So the
build turns `onLibraryUnload` into a bare `ret`. Only this function's first jump is changed,
and only after checking that it is a registered ELF destructor whose bytes are exactly the
expected `endbr64; jmp rel32`; any other binary is refused with a message, never patched
blindly. The Windows binary needs no change: there
`DllMain(DLL_PROCESS_DETACH)` runs before the DLL's static destructors.

This is the normal path. After an fmi2Fatal pythonfmu's instance holds freed Python objects,
and freeing it (or exiting) used them again; the build's guard in front of the library
(wrapper_guard.c, which renames it <model>.pythonfmu.so) never lets a call through after a
Fatal. patch_fmu patches the library behind the guard when there is one.
"""

from __future__ import annotations

import struct
import zipfile
from pathlib import Path

UNLOAD_SYMBOL = b"_ZN12_GLOBAL__N_115onLibraryUnloadEv"  # (anonymous)::onLibraryUnload()
ENDBR64 = b"\xf3\x0f\x1e\xfa"
JMP_REL32, RET = 0xE9, 0xC3
STT_FUNC, SHT_RELA, R_X86_64_RELATIVE = 2, 4, 8
LINUX_BINARY_DIR = "binaries/linux64/"
# what reading a truncated or corrupt ELF file raises (reported as ExitFixError)
MALFORMED = (struct.error, IndexError, ValueError, UnicodeDecodeError)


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


def _symbol(elf: bytes, sections: list, symbol: bytes) -> tuple[int, int]:
    """(address, file offset) of the one function symbol of that name in .symtab."""
    symtab = next((s for s in sections if s[0] == ".symtab"), None)
    if symtab is None:
        raise ExitFixError("the binary has no .symtab (stripped)")
    strtab_offset = sections[symtab[5]][3]
    found = []
    for at in range(symtab[3], symtab[3] + symtab[4], 24):
        st_name, info, _other, shndx, value, _size = struct.unpack_from("<IBBHQQ", elf, at)
        start = strtab_offset + st_name
        if elf[start:start + len(symbol) + 1] == symbol + b"\0" and info & 0xF == STT_FUNC:
            found.append((shndx, value))
    if len(found) != 1:
        raise ExitFixError(f"{len(found)} function symbols {symbol.decode()} (expected 1)")
    shndx, value = found[0]
    if not 0 < shndx < len(sections):
        raise ExitFixError(f"symbol {symbol.decode()} is not defined in a section")
    _, _, addr, offset, _, _ = sections[shndx]
    return value, value - addr + offset


def _destructors(elf: bytes, sections: list) -> set[int]:
    """Addresses in .fini_array (through R_X86_64_RELATIVE relocations, as in a PIC library)."""
    fini = next((s for s in sections if s[0] == ".fini_array"), None)
    if fini is None:
        return set()
    lo, hi = fini[2], fini[2] + fini[4]
    found = set()
    for _name, kind, _addr, offset, size, _link in sections:
        if kind != SHT_RELA:
            continue
        for at in range(offset, offset + size, 24):
            r_offset, r_info, r_addend = struct.unpack_from("<QQq", elf, at)
            if lo <= r_offset < hi and r_info & 0xFFFFFFFF == R_X86_64_RELATIVE:
                found.add(r_addend)
    return found


def symbol_file_offset(elf: bytes, symbol: bytes) -> int:
    """File offset of a function symbol, looked up in the (unstripped) .symtab."""
    try:
        return _symbol(elf, _sections(elf), symbol)[1]
    except MALFORMED as exc:
        raise ExitFixError(f"malformed ELF file ({exc})") from None


def patch_library(elf: bytes) -> tuple[bytes, bool]:
    """Return (patched binary, whether it changed); already-patched binaries are unchanged.

    The function must be exactly the expected one: a registered ELF destructor (its address
    is in .fini_array) starting with `endbr64; jmp rel32` (or, patched, `endbr64; ret`)."""
    try:
        sections = _sections(elf)
        address, at = _symbol(elf, sections, UNLOAD_SYMBOL)
        destructors = _destructors(elf, sections)
    except MALFORMED as exc:
        raise ExitFixError(f"malformed ELF file ({exc})") from None
    if address not in destructors:
        raise ExitFixError("onLibraryUnload is not registered in .fini_array")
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
    libraries = [i.filename for i, _ in entries
                 if i.filename.startswith(LINUX_BINARY_DIR) and i.filename.endswith(".so")]
    # behind the guard (wrapper_guard.py) pythonfmu's library is <model>.pythonfmu.so
    inner = [n for n in libraries if n.endswith(".pythonfmu.so")]
    for info, data in entries:
        if info.filename in (inner or libraries):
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
        try:
            with zipfile.ZipFile(tmp, "w", zipfile.ZIP_DEFLATED) as out:
                for info, data in rewritten:
                    out.writestr(info, data)
            tmp.replace(fmu)
        finally:
            tmp.unlink(missing_ok=True)
    return changed
