"""The layout of every message as this package defines it, and the drift
check against the Rust side.

``describe()`` returns the same JSON shape that the Rust program
``s2s-shm-layout`` (``shm/src/bin/s2s-shm-layout.rs``) prints from the Rust
definitions (``std::mem::offset_of!``, ``size_of_val``, ``type_name``):
each message's name, iceoryx2 type name, size, alignment and every field's
name/type/offset/size; every enum's and bit set's values; the buffer
constants. ``compare(rust, python)`` lists every difference, naming the
message and field.

    s2s-shm-layout | ./dev python -m s2s_bus.layout check -   # exit 1 on drift
    ./dev python -m s2s_bus.layout dump                       # this side's JSON
"""

import ctypes
import json
import sys

from . import flags, msg, services

_SCALARS = {
    ctypes.c_uint8: "u8",
    ctypes.c_uint16: "u16",
    ctypes.c_uint32: "u32",
    ctypes.c_uint64: "u64",
    ctypes.c_int8: "i8",
    ctypes.c_int16: "i16",
    ctypes.c_int32: "i32",
    ctypes.c_int64: "i64",
    ctypes.c_float: "f32",
    ctypes.c_double: "f64",
}


def rust_type(t) -> str:
    """The Rust spelling of a ctypes field type (``[f64; 6]`` for ``c_double * 6``)."""
    if isinstance(t, type) and issubclass(t, ctypes.Array):
        return f"[{rust_type(t._type_)}; {t._length_}]"
    for k, v in _SCALARS.items():
        if t is k or (ctypes.sizeof(t) == ctypes.sizeof(k) and t.__name__ == k.__name__):
            return v
    return t.__name__


def describe() -> dict:
    """This package's layout, in the shape ``s2s-shm-layout`` prints."""
    messages = []
    for cls in msg.MESSAGES:
        fields = []
        for name, t in cls._fields_:
            f = getattr(cls, name)
            fields.append({"name": name, "type": rust_type(t), "offset": f.offset, "size": f.size})
        messages.append(
            {
                "name": cls.__name__,
                "type_name": cls.type_name(),
                "size": ctypes.sizeof(cls),
                "align": ctypes.alignment(cls),
                "fields": fields,
            }
        )
    enums = {e.__name__: {msg.enum_variant_name(m): int(m) for m in e} for e in msg.ENUMS}
    bitsets = {f.__name__: {m.name: int(m) for m in f} for f in flags.FLAGS}
    constants = {
        "SCHEMA_VERSION": msg.SCHEMA_VERSION,
        "OBSERVATION_MAX_BUFFER": services.OBSERVATION_MAX_BUFFER,
        "ACTION_MAX_BUFFER": services.ACTION_MAX_BUFFER,
        "STEP_MAX_BUFFER": services.STEP_MAX_BUFFER,
        "COMMAND_MAX_BUFFER": services.COMMAND_MAX_BUFFER,
        "COMMAND_RESULT_HISTORY": services.COMMAND_RESULT_HISTORY,
        "CAMERA_MAX_BUFFER": services.CAMERA_MAX_BUFFER,
        "DEFAULT_NAMESPACE": services.DEFAULT_NAMESPACE,
    }
    return {"messages": messages, "enums": enums, "flags": bitsets, "constants": constants}


def _cmp_maps(kind: str, name: str, rust: dict, py: dict, out: list) -> None:
    for k in rust.keys() - py.keys():
        out.append(f"{kind} {name}: {k} = {rust[k]!r} is only in Rust")
    for k in py.keys() - rust.keys():
        out.append(f"{kind} {name}: {k} = {py[k]!r} is only in Python")
    for k in rust.keys() & py.keys():
        if rust[k] != py[k]:
            out.append(f"{kind} {name}: {k} is {rust[k]!r} in Rust, {py[k]!r} in Python")


def compare(rust: dict, py: dict) -> list:
    """Every difference between the Rust and the Python layout, as messages naming message and field."""
    out = []
    rm = {m["name"]: m for m in rust["messages"]}
    pm = {m["name"]: m for m in py["messages"]}
    for n in rm.keys() - pm.keys():
        out.append(f"message {n} is only in Rust (add it to python/s2s_bus/msg.py)")
    for n in pm.keys() - rm.keys():
        out.append(f"message {n} is only in Python")
    for n in [m["name"] for m in rust["messages"] if m["name"] in pm]:
        r, p = rm[n], pm[n]
        if r["type_name"] != p["type_name"]:
            out.append(
                f"{n}: iceoryx2 type name is {r['type_name']!r} in Rust, {p['type_name']!r} in Python "
                f"(a version bumped on one side only; SCHEMA in python/s2s_bus/msg.py, #[type_name] in shm/src/msg.rs)"
            )
        for k in ("size", "align"):
            if r[k] != p[k]:
                out.append(f"{n}: {k} is {r[k]} in Rust, {p[k]} in Python")
        rf = {f["name"]: (i, f) for i, f in enumerate(r["fields"])}
        pf = {f["name"]: (i, f) for i, f in enumerate(p["fields"])}
        for f in r["fields"]:
            if f["name"] not in pf:
                out.append(f"{n}.{f['name']}: only in Rust ({f['type']} at offset {f['offset']})")
        for f in p["fields"]:
            if f["name"] not in rf:
                out.append(f"{n}.{f['name']}: only in Python ({f['type']} at offset {f['offset']})")
        for f in r["fields"]:
            if f["name"] not in pf:
                continue
            (ri, a), (pi, b) = rf[f["name"]], pf[f["name"]]
            for k in ("type", "offset", "size"):
                if a[k] != b[k]:
                    out.append(f"{n}.{f['name']}: {k} is {a[k]!r} in Rust, {b[k]!r} in Python")
            if ri != pi:
                out.append(f"{n}.{f['name']}: field #{ri} in Rust, #{pi} in Python")
    for kind, key in (("enum", "enums"), ("bit set", "flags")):
        for n in rust[key].keys() | py[key].keys():
            if n not in py[key]:
                out.append(f"{kind} {n} is only in Rust")
            elif n not in rust[key]:
                out.append(f"{kind} {n} is only in Python")
            else:
                _cmp_maps(kind, n, rust[key][n], py[key][n], out)
    _cmp_maps("constant", "set", rust["constants"], py["constants"], out)
    return out


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if argv[:1] == ["dump"]:
        json.dump(describe(), sys.stdout, indent=1)
        print()
        return 0
    if argv[:1] == ["check"] and len(argv) == 2:
        src = sys.stdin if argv[1] == "-" else open(argv[1])
        rust = json.load(src)
        diffs = compare(rust, describe())
        if diffs:
            print(f"s2s_bus layout drift: {len(diffs)} difference(s) between shm/src (Rust) and python/s2s_bus:")
            for d in diffs:
                print(f"  {d}")
            return 1
        n = sum(len(m["fields"]) for m in rust["messages"])
        print(f"s2s_bus layout matches Rust: {len(rust['messages'])} messages, {n} fields, "
              f"{len(rust['enums'])} enums, {len(rust['flags'])} bit sets")
        return 0
    print("usage: python -m s2s_bus.layout dump | check RUST.json|-", file=sys.stderr)
    return 2


if __name__ == "__main__":
    sys.exit(main())
