"""Structural checks of the native module inside a wheel, for the platforms this machine cannot
run: the file is a shared library of the right format and CPU, exports the CPython entry point
`PyInit_meshflow_native`, and links only libraries that every supported system of its
platform has (plus, for the abi3 module, the stable-ABI Python library where that platform
links one). For Linux it also checks the glibc symbol versions against the wheel's manylinux
tag, and that the tag admits glibc 2.28; for macOS the minimum OS against the tag, and that the
tag admits macOS 11.2. Pure Python (ELF, PE and Mach-O are read by hand), so it runs in any
venv on any OS.

    python tools/release/binary_check.py WHEEL...
    python tools/release/binary_check.py --auditwheel WHEEL...   # also auditwheel's verdict

Each check returns a list of problems (empty: sound); `check_wheel` is what the tests and
`make release` call.
"""
from __future__ import annotations

import re
import struct
import sys
import zipfile
from dataclasses import dataclass, field

ENTRY = "PyInit_meshflow_native"

# Libraries the manylinux policies (PEP 600, auditwheel's policy.json) allow a wheel to link:
# part of glibc or of the GCC runtime that every manylinux system has.
LINUX_ALLOWED = {
    "libc.so.6", "libm.so.6", "libdl.so.2", "librt.so.1", "libpthread.so.0", "libgcc_s.so.1",
    "libstdc++.so.6", "libutil.so.1", "libcrypt.so.1", "libnsl.so.1",
    "ld-linux-x86-64.so.2", "ld-linux-aarch64.so.1",
}
# Windows system DLLs present on every Windows 10/11 (the Universal CRT's api sets included),
# and python3.dll, the stable-ABI library that every CPython 3 on Windows ships (Blender's too).
WINDOWS_ALLOWED = {
    "kernel32.dll", "ntdll.dll", "advapi32.dll", "bcrypt.dll", "bcryptprimitives.dll",
    "userenv.dll", "ws2_32.dll", "user32.dll", "ole32.dll", "shell32.dll", "oleaut32.dll",
    "msvcrt.dll", "synchronization.dll", "python3.dll",
}
WINDOWS_ALLOWED_PREFIXES = ("api-ms-win-",)
# macOS: the system library (libSystem is libc, libm, libpthread, ...), the system C++ and
# iconv libraries, and Apple's frameworks. Python itself is resolved at load time
# (`-undefined dynamic_lookup`), never linked.
MACOS_ALLOWED = {"/usr/lib/libSystem.B.dylib", "/usr/lib/libc++.1.dylib", "/usr/lib/libiconv.2.dylib",
                 "/usr/lib/libresolv.9.dylib", "/usr/lib/libobjc.A.dylib"}
MACOS_ALLOWED_PREFIXES = ("/System/Library/Frameworks/",)
# Blender 4.2, the add-on's blender_version_min, runs on macOS 11.2 and later.
MACOS_MIN_SUPPORTED = (11, 2)
# The oldest glibc the Linux wheel must load on: 2.28, RHEL/Rocky 8's, which Blender supports.
GLIBC_MIN_SUPPORTED = (2, 28)


@dataclass
class Binary:
    """What the checks need from a shared library, whatever its format."""
    format: str  # "elf", "pe" or "macho"
    machine: str  # "x86_64" or "aarch64"
    exports: set[str] = field(default_factory=set)
    needed: list[str] = field(default_factory=list)
    # ELF: the versions of glibc (GLIBC_x.y) the library requires.
    glibc_versions: set[tuple[int, ...]] = field(default_factory=set)
    # Mach-O: the lowest OS version it declares (LC_BUILD_VERSION / LC_VERSION_MIN_MACOSX).
    macos_min: tuple[int, ...] | None = None


class FormatError(ValueError):
    pass


def _cstr(data: bytes, offset: int) -> str:
    end = data.index(b"\0", offset)
    return data[offset:end].decode("utf-8", "replace")


# ---------------------------------------------------------------------------------------- ELF

def read_elf(data: bytes) -> Binary:
    """64-bit little-endian ELF: dynamic symbols, DT_NEEDED and the GLIBC version needs."""
    if data[:4] != b"\x7fELF" or data[4] != 2 or data[5] != 1:
        raise FormatError("not a 64-bit little-endian ELF file")
    e_type, e_machine = struct.unpack_from("<HH", data, 16)
    if e_type != 3:
        raise FormatError(f"ELF type {e_type}, not a shared object (3)")
    machine = {62: "x86_64", 183: "aarch64"}.get(e_machine, f"elf-machine-{e_machine}")
    shoff, = struct.unpack_from("<Q", data, 40)
    shentsize, shnum = struct.unpack_from("<HH", data, 58)
    sections = []
    for i in range(shnum):
        name, stype, _flags, _addr, offset, size, link, _info, _align, entsize = struct.unpack_from(
            "<IIQQQQIIQQ", data, shoff + i * shentsize)
        sections.append((stype, offset, size, link, entsize))
    binary = Binary("elf", machine)
    for stype, offset, size, link, entsize in sections:
        strtab = sections[link][1] if link < len(sections) else 0
        if stype == 11:  # SHT_DYNSYM: defined global symbols are the exports
            for j in range(size // entsize):
                st_name, st_info, _other, st_shndx = struct.unpack_from("<IBBH", data, offset + j * entsize)
                if st_shndx != 0 and (st_info >> 4) in (1, 2):  # defined, GLOBAL or WEAK
                    binary.exports.add(_cstr(data, strtab + st_name))
        elif stype == 6:  # SHT_DYNAMIC
            for j in range(size // 16):
                tag, val = struct.unpack_from("<qQ", data, offset + j * 16)
                if tag == 1:  # DT_NEEDED
                    binary.needed.append(_cstr(data, strtab + val))
                elif tag == 0:
                    break
        elif stype == 0x6FFFFFFE:  # SHT_GNU_verneed
            pos = offset
            while True:
                _ver, cnt, _file, aux, nxt = struct.unpack_from("<HHIII", data, pos)
                apos = pos + aux
                for _ in range(cnt):
                    _hash, _flags, _other, vname, anext = struct.unpack_from("<IHHII", data, apos)
                    version = _cstr(data, strtab + vname)
                    if m := re.fullmatch(r"GLIBC_(\d+(?:\.\d+)*)", version):
                        binary.glibc_versions.add(tuple(int(p) for p in m.group(1).split(".")))
                    apos += anext
                if nxt == 0:
                    break
                pos += nxt
    return binary


# ----------------------------------------------------------------------------------------- PE

def read_pe(data: bytes) -> Binary:
    """PE32+ DLL: the export names and the imported DLLs."""
    if data[:2] != b"MZ":
        raise FormatError("not a PE file (no MZ header)")
    pe, = struct.unpack_from("<I", data, 0x3C)
    if data[pe:pe + 4] != b"PE\0\0":
        raise FormatError("not a PE file (no PE signature)")
    machine, nsections, _ts, _sym, _nsym, opt_size, characteristics = struct.unpack_from("<HHIIIHH", data, pe + 4)
    if not characteristics & 0x2000:
        raise FormatError("PE file is not a DLL")
    opt = pe + 24
    if struct.unpack_from("<H", data, opt)[0] != 0x20B:
        raise FormatError("not a PE32+ (64-bit) image")
    ndirs, = struct.unpack_from("<I", data, opt + 108)
    dirs = [struct.unpack_from("<II", data, opt + 112 + 8 * i) for i in range(min(ndirs, 16))]
    sec_table = opt + opt_size
    sections = [struct.unpack_from("<IIII", data, sec_table + 40 * i + 8) for i in range(nsections)]

    def offset_of(rva: int) -> int:
        for vsize, vaddr, rawsize, rawptr in sections:
            if vaddr <= rva < vaddr + max(vsize, rawsize):
                return rawptr + rva - vaddr
        raise FormatError(f"RVA {rva:#x} is in no section")

    binary = Binary("pe", {0x8664: "x86_64", 0xAA64: "aarch64"}.get(machine, f"pe-machine-{machine:#x}"))
    export_rva, export_size = dirs[0]
    if export_rva:
        e = offset_of(export_rva)
        nnames, = struct.unpack_from("<I", data, e + 24)
        names_rva, = struct.unpack_from("<I", data, e + 32)
        names = offset_of(names_rva)
        for i in range(nnames):
            binary.exports.add(_cstr(data, offset_of(struct.unpack_from("<I", data, names + 4 * i)[0])))
    import_rva, _ = dirs[1]
    if import_rva:
        pos = offset_of(import_rva)
        while True:
            _ilt, _ts, _fwd, name_rva, _iat = struct.unpack_from("<IIIII", data, pos)
            if name_rva == 0:
                break
            binary.needed.append(_cstr(data, offset_of(name_rva)))
            pos += 20
    return binary


# ------------------------------------------------------------------------------------- Mach-O

def read_macho(data: bytes) -> Binary:
    """64-bit Mach-O dylib/bundle: linked dylibs, the minimum macOS, exported symbols."""
    magic, cputype, _sub, filetype, ncmds, _size, _flags = struct.unpack_from("<IiiIIII", data, 0)
    if magic != 0xFEEDFACF:
        raise FormatError("not a 64-bit little-endian Mach-O file")
    if filetype not in (6, 8):  # MH_DYLIB, MH_BUNDLE
        raise FormatError(f"Mach-O file type {filetype} is not a dylib or bundle")
    machine = {0x01000007: "x86_64", 0x0100000C: "aarch64"}.get(cputype, f"macho-cpu-{cputype:#x}")
    binary = Binary("macho", machine)
    symtab_exports: set[str] = set()
    trie = None
    pos = 32
    for _ in range(ncmds):
        cmd, cmdsize = struct.unpack_from("<II", data, pos)
        if cmd in (0xC, 0x80000018, 0x1F | 0x80000000):  # LC_LOAD_DYLIB, LC_LOAD_WEAK_DYLIB, LC_REEXPORT_DYLIB
            name_off, = struct.unpack_from("<I", data, pos + 8)
            binary.needed.append(_cstr(data, pos + name_off))
        elif cmd == 0x32:  # LC_BUILD_VERSION
            _platform, minos = struct.unpack_from("<II", data, pos + 8)
            binary.macos_min = (minos >> 16, (minos >> 8) & 0xFF, minos & 0xFF)
        elif cmd == 0x24:  # LC_VERSION_MIN_MACOSX
            minos, = struct.unpack_from("<I", data, pos + 8)
            binary.macos_min = (minos >> 16, (minos >> 8) & 0xFF, minos & 0xFF)
        elif cmd == 0x2:  # LC_SYMTAB
            symoff, nsyms, stroff, _strsize = struct.unpack_from("<IIII", data, pos + 8)
            for i in range(nsyms):
                strx, ntype, sect, _desc, _value = struct.unpack_from("<IBBHQ", data, symoff + 16 * i)
                if ntype & 0xE0 == 0 and ntype & 0x0E == 0x0E and ntype & 0x01:  # N_SECT | N_EXT
                    symtab_exports.add(_strip_underscore(_cstr(data, stroff + strx)))
        elif cmd == 0x80000033:  # LC_DYLD_EXPORTS_TRIE
            trie = struct.unpack_from("<II", data, pos + 8)
        elif cmd in (0x22, 0x80000022):  # LC_DYLD_INFO(_ONLY): the export trie is its last pair
            trie = struct.unpack_from("<II", data, pos + 40)
        pos += cmdsize
    # dyld (and so CPython's dlsym of PyInit_*) finds symbols through the export trie; the
    # symbol table is only a fallback for files that have no trie.
    if trie is not None and trie[1]:
        binary.exports = {_strip_underscore(n) for n in _export_trie(data, trie[0], trie[1])}
    else:
        binary.exports = symtab_exports
    return binary


def _strip_underscore(name: str) -> str:
    return name[1:] if name.startswith("_") else name


def _uleb128(data: bytes, pos: int) -> tuple[int, int]:
    value = shift = 0
    while True:
        byte = data[pos]
        pos += 1
        value |= (byte & 0x7F) << shift
        shift += 7
        if byte < 0x80:
            return value, pos


def _export_trie(data: bytes, offset: int, size: int) -> list[str]:
    """Names in a Mach-O export trie (dyld's prefix tree: each node holds its terminal
    information, then its edges as a label and the child's offset in the trie)."""
    names, stack, seen = [], [(0, "")], set()
    while stack:
        node, prefix = stack.pop()
        if node >= size or node in seen:
            raise FormatError("malformed export trie")
        seen.add(node)
        pos = offset + node
        terminal, pos = _uleb128(data, pos)
        if terminal:
            names.append(prefix)
        pos += terminal
        children = data[pos]
        pos += 1
        for _ in range(children):
            label = _cstr(data, pos)
            pos += len(label.encode()) + 1
            child, pos = _uleb128(data, pos)
            stack.append((child, prefix + label))
    return names


def read_binary(data: bytes) -> Binary:
    if data[:4] == b"\x7fELF":
        return read_elf(data)
    if data[:2] == b"MZ":
        return read_pe(data)
    if data[:4] == b"\xcf\xfa\xed\xfe":
        return read_macho(data)
    raise FormatError("neither ELF, PE nor Mach-O")


# ------------------------------------------------------------------------------------ policies

def wheel_platform(wheel_name: str) -> str:
    """The platform tag of a wheel file name (`...-cp311-abi3-manylinux_2_28_x86_64.whl`)."""
    return wheel_name[:-len(".whl")].split("-")[-1]


def expected_for(platform_tag: str) -> tuple[str, str, str]:
    """(format, machine, module file suffix) a wheel with this platform tag must carry."""
    machine = "aarch64" if platform_tag.endswith(("aarch64", "arm64")) else "x86_64"
    if platform_tag.startswith(("manylinux", "musllinux", "linux")):
        return "elf", machine, ".abi3.so"
    if platform_tag.startswith("win"):
        return "pe", "aarch64" if platform_tag.endswith("arm64") else "x86_64", ".pyd"
    if platform_tag.startswith("macosx"):
        return "macho", machine, ".abi3.so"
    raise FormatError(f"unknown wheel platform tag {platform_tag!r}")


def check_binary(binary: Binary, platform_tag: str) -> list[str]:
    """Problems of a module built for `platform_tag` (a wheel platform tag)."""
    fmt, machine, _ = expected_for(platform_tag)
    problems = []
    if binary.format != fmt or binary.machine != machine:
        problems.append(f"is {binary.format}/{binary.machine}, the tag {platform_tag} needs {fmt}/{machine}")
    if ENTRY not in binary.exports:
        problems.append(f"does not export {ENTRY}")
    if fmt == "elf":
        for lib in binary.needed:
            if lib not in LINUX_ALLOWED:
                problems.append(f"links {lib}, which manylinux systems need not have")
        if m := re.match(r"manylinux_(\d+)_(\d+)_", platform_tag):
            tag = (int(m.group(1)), int(m.group(2)))
            too_new = sorted(v for v in binary.glibc_versions if v[:2] > tag)
            if too_new:
                problems.append("needs glibc " + ", ".join(".".join(map(str, v)) for v in too_new)
                                + f", newer than its tag's {tag[0]}.{tag[1]}")
            if tag > GLIBC_MIN_SUPPORTED:
                problems.append(f"tag {platform_tag} excludes glibc {GLIBC_MIN_SUPPORTED[0]}.{GLIBC_MIN_SUPPORTED[1]}"
                                " (RHEL/Rocky 8), which Blender supports")
        elif not platform_tag.startswith("musllinux"):
            problems.append(f"tag {platform_tag} is not a manylinux tag")
    elif fmt == "pe":
        for lib in binary.needed:
            low = lib.lower()
            if low not in WINDOWS_ALLOWED and not low.startswith(WINDOWS_ALLOWED_PREFIXES):
                problems.append(f"imports {lib}, which is not a Windows system DLL")
        if not any(lib.lower() == "python3.dll" for lib in binary.needed):
            problems.append("does not import python3.dll, the stable-ABI Python library")
    elif fmt == "macho":
        for lib in binary.needed:
            if lib not in MACOS_ALLOWED and not lib.startswith(MACOS_ALLOWED_PREFIXES):
                problems.append(f"links {lib}, which is not a macOS system library")
        if m := re.match(r"macosx_(\d+)_(\d+)_", platform_tag):
            tag = (int(m.group(1)), int(m.group(2)))
            if binary.macos_min is None:
                problems.append("declares no minimum macOS version")
            elif binary.macos_min[:2] > tag:
                problems.append(f"needs macOS {binary.macos_min}, newer than its tag's {tag}")
            if tag > MACOS_MIN_SUPPORTED:
                problems.append(f"tag {platform_tag} excludes macOS {MACOS_MIN_SUPPORTED}, which Blender 4.2 supports")
    return problems


def check_wheel(path: str) -> list[str]:
    """Problems of one meshflow_native wheel: its tags, its one native module, that module."""
    name = path.replace("\\", "/").rsplit("/", 1)[-1]
    parts = name[:-len(".whl")].split("-")
    if len(parts) != 5 or parts[2:4] != ["cp311", "abi3"]:
        return [f"{name}: not a cp311-abi3 wheel name"]
    tag = parts[4]
    try:
        _, _, suffix = expected_for(tag)
    except FormatError as e:
        return [f"{name}: {e}"]
    with zipfile.ZipFile(path) as zf:
        modules = [n for n in zf.namelist() if n.startswith("meshflow_native/") and n.endswith((".so", ".pyd"))]
        if len(modules) != 1:
            return [f"{name}: holds {len(modules)} native modules {modules}, expected one"]
        module = modules[0]
        if not module.endswith(suffix):
            return [f"{name}: module {module} should end in {suffix}"]
        wheel_meta = [n for n in zf.namelist() if n.endswith(".dist-info/WHEEL")]
        declared = zf.read(wheel_meta[0]).decode() if wheel_meta else ""
        problems = [] if f"Tag: cp311-abi3-{tag}" in declared else [f"{name}: WHEEL does not declare cp311-abi3-{tag}"]
        try:
            binary = read_binary(zf.read(module))
        except (FormatError, struct.error, ValueError) as e:
            return problems + [f"{name}: {module}: {e}"]
    return problems + [f"{name}: {module} {p}" for p in check_binary(binary, tag)]


def auditwheel_problems(path: str) -> list[str]:
    """auditwheel's own verdict on a manylinux wheel (needs auditwheel in this Python): the most
    compatible tag it finds must be at least as old as the wheel's tag."""
    import subprocess
    tag = wheel_platform(path)
    if not tag.startswith("manylinux_"):
        return []
    shown = subprocess.run([sys.executable, "-m", "auditwheel", "show", path], capture_output=True, text=True)
    text = " ".join(shown.stdout.split())
    m = re.search(r'consistent with the following platform tag: "manylinux_(\d+)_(\d+)_', text)
    if shown.returncode != 0 or not m:
        return [f"auditwheel show failed: {shown.stderr.strip() or text}"]
    found = (int(m.group(1)), int(m.group(2)))
    wanted = tuple(int(x) for x in tag.split("_")[1:3])
    return [] if found <= wanted else [f"auditwheel: consistent only with manylinux_{found[0]}_{found[1]}"]


def main(argv: list[str]) -> int:
    use_auditwheel = "--auditwheel" in argv
    argv = [a for a in argv if a != "--auditwheel"]
    if not argv:
        print(__doc__)
        return 2
    failed = False
    for path in argv:
        problems = check_wheel(path) + (auditwheel_problems(path) if use_auditwheel else [])
        failed |= bool(problems)
        print(f"{'FAIL' if problems else 'ok  '} {path}")
        for p in problems:
            print(f"     {p}")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
