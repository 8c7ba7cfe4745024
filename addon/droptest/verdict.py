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


# Checks that only mean something once the body has landed and settled: the shape it
# recovers, and how high it bounced (a run cut off mid-bounce has not shown its bounce).
_NEEDS_SETTLING = ("final_volume", "final_squash", "bounce")

PASS, FAIL, INCONCLUSIVE = "PASS", "FAIL", "INCONCLUSIVE"

# Shortest edge over the median edge below which a blow-up is blamed on sliver springs: the
# sliver that blew up a 642-vertex sphere at frame 2 at Blender's 300 solver steps per frame
# was 0.001 (the drop test's 3,000 steps hold it; 0.0001 still blows up), a 100x shorter edge
# 0.01 still falls intact.
SLIVER_EDGE_RATIO = 0.01


def _too_short(summary):
    """Why the run cannot be judged yet, or None when it covers contact and settling."""
    frames = summary["frames"]
    if summary["contact_frame"] is None:
        return (f"no floor contact in {frames} frames (the lowest point is still "
                f"{summary['final_bottom']:.2f} sizes above the floor); run more frames")
    if not summary["settled"]:
        return (f"first contact at frame {summary['contact_frame']} but the body has not "
                f"settled on the floor by frame {frames} (still bouncing); run more frames")
    return None


def judge(summary, thresholds, rest_volume_ok, precheck):
    """The checks and the overall verdict.

    Contract: `status` is FAIL when a required check that can be judged fails (a blow-up, a
    self-intersecting body and a deep penetration fail at any length); INCONCLUSIVE when
    nothing failed but the run ended before the body touched the floor and settled on it
    (then the bounce and final-shape checks are not judged); PASS only when every required
    check passed over a run that covered contact, bounce and settling. `passed` is True
    exactly for PASS.
    """
    t = thresholds
    checks = [precheck_entry(precheck)]
    checks.append(_check("closed_volume", rest_volume_ok, None, None,
                         "rest shape encloses a volume" if rest_volume_ok else "rest shape encloses no volume (open or inside-out)"))
    if summary["exploded"]:
        ratio = precheck.get("shortest_edge_over_median")
        hint = ""
        if ratio is not None and ratio < SLIVER_EDGE_RATIO:
            hint = (f"; its shortest edge is {ratio:.2g} of the median edge, a spring too stiff for the solver "
                    "(drop it at a vertex budget, which relaxes the mesh)")
        checks.append(_check("stable", False, summary["first_invalid_frame"], None,
                             f"the soft-body solver blew up at frame {summary['first_invalid_frame']} "
                             f"(NaN or runaway coordinates); frames from there on are not measured{hint}"))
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
    contact = summary["contact_frame"]
    checks.append(_check("contact", contact is not None, contact, None,
                         f"first floor contact at frame {contact}" if contact is not None else "never touched the floor"))
    settle = summary["settle_frame"]
    checks.append(_check("settled", settle is not None, settle, t.rest_window_frames,
                         f"on the floor from frame {settle} to the end" if settle is not None
                         else "not settled on the floor by the last frame"))
    at_rest = summary["comes_to_rest"]
    checks.append(_check("at_rest", at_rest, summary["final_max_speed"], t.rest_speed,
                         "comes to rest" if at_rest else "still moving at the last frame", required=False))

    too_short = None if summary["exploded"] else _too_short(summary)
    if too_short is not None:
        for check in checks:
            if check["name"] in _NEEDS_SETTLING and not check["passed"]:
                check["required"] = False
                check["message"] += " (not judged: the run ended before the body settled)"
    failed = [c for c in checks if c["required"] and not c["passed"] and c["name"] not in ("contact", "settled")]
    if failed:
        status, reason = FAIL, "; ".join(c["message"] for c in failed)
    elif too_short is not None:
        status, reason = INCONCLUSIVE, too_short
    else:
        status, reason = PASS, (f"landed at frame {contact}, settled from frame {settle}; every check passed")
    return {"passed": status == PASS, "status": status, "reason": reason,
            "failed": [c["name"] for c in failed], "checks": checks}
