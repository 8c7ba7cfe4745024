"""Pass/fail verdict of a drop test: each check names its value and its limit."""


def _check(name, passed, value, limit, message, required=True):
    return {"name": name, "passed": bool(passed), "value": value, "limit": limit, "required": required, "message": message}


def _at_least(name, value, limit, what):
    if value is None:
        return _check(name, False, None, limit, f"{what} is undefined")
    ok = value >= limit
    return _check(name, ok, value, limit, f"{what} {value:.3f} {'>=' if ok else '<'} {limit}")


def _at_most(name, value, limit, what):
    if value is None:
        return _check(name, False, None, limit, f"{what} is undefined")
    ok = value <= limit
    return _check(name, ok, value, limit, f"{what} {value:.3f} {'<=' if ok else '>'} {limit}")


def precheck_entry(precheck):
    """The native checker's verdict on the body before it is dropped."""
    if not precheck["available"]:
        return _check("checker", False, None, None, f"native checker unavailable: {precheck['error']}")
    faces = precheck["self_intersecting_faces"]
    reasons = precheck["reasons"]
    ok = precheck["soft_body_ready"] and faces == 0
    if ok:
        message = "soft-body ready, no self-intersections"
    else:
        # The checker's reasons already name self-intersections when there are any.
        parts = list(reasons) or ([f"{faces} self-intersecting faces"] if faces else [])
        message = "not soft-body ready: " + "; ".join(parts) if parts else "not soft-body ready"
    return _check("checker", ok, faces, 0, message)


def judge(summary, thresholds, rest_volume_ok, precheck):
    """List of checks and the overall verdict: passed when every required check passes."""
    t = thresholds
    checks = [precheck_entry(precheck)]
    checks.append(_check("closed_volume", rest_volume_ok, None, None,
                         "rest shape encloses a volume" if rest_volume_ok else "rest shape encloses no volume (open or inside-out)"))
    if summary["exploded"]:
        checks.append(_check("stable", False, summary["first_invalid_frame_index"], None,
                             f"simulation exploded (NaN or runaway) at frame index {summary['first_invalid_frame_index']}"))
    else:
        checks.append(_check("stable", True, None, None, "no NaN or explosion"))
    checks.append(_at_most("penetration", summary["max_penetration"], t.max_penetration, "max floor penetration / size"))
    checks.append(_at_least("min_volume", summary["min_volume_ratio"], t.min_volume_ratio, "min volume ratio"))
    final_volume = summary["final_volume_ratio"]
    if final_volume is None:
        checks.append(_check("final_volume", False, None, [t.final_volume_ratio_low, t.final_volume_ratio_high], "final volume ratio is undefined"))
    else:
        ok = t.final_volume_ratio_low <= final_volume <= t.final_volume_ratio_high
        checks.append(_check("final_volume", ok, final_volume, [t.final_volume_ratio_low, t.final_volume_ratio_high],
                             f"final volume ratio {final_volume:.3f} {'within' if ok else 'outside'} [{t.final_volume_ratio_low}, {t.final_volume_ratio_high}]"))
    checks.append(_at_least("min_squash", summary["min_squash_ratio"], t.min_squash_ratio, "min squash ratio"))
    checks.append(_at_least("final_squash", summary["final_squash_ratio"], t.final_squash_ratio, "final squash ratio"))
    checks.append(_at_most("edge_stretch", summary["max_edge_stretch"], t.max_edge_stretch, "max edge stretch"))
    checks.append(_at_most("bounce", summary["max_bounce_ratio"], t.max_bounce_ratio, "highest bounce / drop height"))
    at_rest = summary["comes_to_rest"]
    checks.append(_check("at_rest", at_rest, summary["final_max_speed"], t.rest_speed,
                         "comes to rest" if at_rest else "still moving at the last frame", required=False))
    failed = [c for c in checks if c["required"] and not c["passed"]]
    return {"passed": not failed, "failed": [c["name"] for c in failed], "checks": checks}
