"""The native checker's look at the body before it is dropped.

Self-intersections and unwelded or disconnected shells make a soft body misbehave in ways a
short simulation may not show, so the verdict asks the real checker (the Rust core through
`meshflow_native`, shipped as the extension's wheel) rather than guessing from the motion.
"""
import numpy as np


def _native_module():
    # The same import as the add-on's `lib.native()`; done here so this package also runs
    # outside the add-on (the scene script and the benchmark load it on its own).
    try:
        import meshflow_native
    except ImportError as error:
        return None, f"cannot import meshflow_native ({error})"
    if not hasattr(meshflow_native, "check"):
        return None, "meshflow_native has no check()"
    return meshflow_native, None


def _count(value):
    """The checker reports a face list or a count; the verdict wants the count."""
    if value is None:
        return 0
    if isinstance(value, (int, np.integer)):
        return int(value)
    return len(value)


def run_precheck(positions, triangles):
    native, error = _native_module()
    if native is None:
        return {"available": False, "error": error}
    try:
        report = native.check(
            np.ascontiguousarray(positions, dtype=np.float32),
            np.ascontiguousarray(triangles, dtype=np.int32),
        )
    except Exception as failure:  # the checker's own error names the problem; keep it
        return {"available": False, "error": f"checker failed: {failure}"}
    reasons = report.get("reasons", [])
    result = {
        "available": True,
        "error": None,
        "soft_body_ready": bool(report.get("soft_body_ready", False)),
        "self_intersecting_faces": _count(report.get("self_intersecting_faces")),
        "reasons": [str(r) for r in reasons],
    }
    # A few of the checker's counts, so the drop-test report explains its verdict alone.
    for key in ("self_intersections_checked", "watertight", "shells", "boundary_edges",
                "non_manifold_edges", "unwelded_vertices", "degenerate_faces"):
        if key in report:
            value = report[key]
            result[key] = bool(value) if isinstance(value, bool) else _count(value)
    return result
