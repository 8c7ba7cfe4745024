//! The genus at the radius where the closing first encloses a volume, when the ladder's
//! later rungs only lose tunnels from there.
//!
//! On a clean, evenly sampled cloud the sampling's own gaps are sealed by the time the
//! closing stops leaking (that is what "encloses" measures), so the tunnels still open at
//! the first enclosing rung are the shape's. Holes only a little wider than the sampling's
//! largest empty discs (a plate's holes of 5 spacings' radius, on a grid of 2 spacings)
//! then close one by one over the next rungs (the thickening's 3/4 voxel and the grid's
//! resolution close a hole at about its radius less one spacing), and the run test of
//! [`super::persistence`] finds its three agreeing rungs only after some of them closed:
//! a plate with 5 holes read 5, 5, 4, 4, 3, 3, 3 from 3.75 d and was given genus 3.
//! A leaking start (the noisy plates' 68, 16, 2, ...; a pore at one radius) does not
//! agree with its next rung, so it is not taken. The other way round, a run whose genus is
//! above that of an agreeing start is parts that touch as the radius grows
//! ([`unbridged_rung`]).
use super::persistence::RadiusSample;

/// Rungs in a row from the first enclosing one that must agree on their genus and
/// number of pieces.
pub const EARLY_AGREEING: usize = 2;

/// The rung to take instead of the run test's `chosen`: the first enclosing rung `e`
/// when a leaking rung comes before it (so it is where the closing stopped leaking), it
/// comes before `chosen`, the [`EARLY_AGREEING`] rungs from `e` enclose and agree
/// on genus and pieces, and every rung from `e` to `chosen` encloses and has no more
/// tunnels than the rung before it. Otherwise `chosen`. Reads only rungs up to `chosen`.
pub fn first_enclosing_rung(ladder: &[RadiusSample], chosen: usize) -> usize {
    let Some(e) = ladder.iter().position(|s| s.encloses) else {
        return chosen;
    };
    // Rung 0 enclosing says nothing about when the sampling's gaps sealed (a noisy frame of
    // genus 3 read 4, 4, 3, 3, ... from the ladder's first rung on).
    if e == 0 || e >= chosen || e + EARLY_AGREEING > ladder.len() {
        return chosen;
    }
    let agree = (e..e + EARLY_AGREEING)
        .all(|j| ladder[j].encloses && ladder[j].genus == ladder[e].genus && ladder[j].components == ladder[e].components);
    let never_rises = (e..chosen).all(|j| ladder[j].encloses && ladder[j + 1].encloses && ladder[j + 1].genus <= ladder[j].genus);
    if agree && never_rises {
        e
    } else {
        chosen
    }
}

/// The rung to take instead of `chosen` (the run test's, after [`first_enclosing_rung`])
/// when it has more tunnels than the first enclosing rung `e`, rungs `e` and `e + 1`
/// agree on their genus and pieces, and `chosen` has as many pieces: a closing only
/// creates tunnels by bridging, so tunnels born as the radius grows are parts that touch
/// (a noisy knot's strands: 1, 1, 5, 8, 5, 1, … from 3 d, where the run test took the 5s;
/// a noisy horse's legs: 0, 0, 1, 2, 2, 3, …), not holes. Unlike
/// [`first_enclosing_rung`] this holds from the ladder's first rung on: the start's genus
/// is the lower one. Otherwise `chosen`.
pub fn unbridged_rung(ladder: &[RadiusSample], chosen: usize) -> usize {
    let Some(e) = ladder.iter().position(|s| s.encloses) else {
        return chosen;
    };
    if e >= chosen || e + EARLY_AGREEING > ladder.len() {
        return chosen;
    }
    let agree = (e..e + EARLY_AGREEING)
        .all(|j| ladder[j].encloses && ladder[j].genus == ladder[e].genus && ladder[j].components == ladder[e].components);
    if agree && ladder[chosen].genus > ladder[e].genus && ladder[chosen].components == ladder[e].components {
        e
    } else {
        chosen
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::wrap::persistence::tests::ladder;

    #[test]
    fn holes_that_close_one_by_one_keep_the_first_enclosing_genus() {
        // A 5-holed plate, clean: the run test's three agreeing rungs come at genus 3.
        let l = ladder(&[None, None, None, Some(5), Some(5), Some(4), Some(4), Some(3), Some(3), Some(3)]);
        assert_eq!(first_enclosing_rung(&l, 7), 3);
    }

    #[test]
    fn tunnels_born_as_the_radius_grows_are_bridges() {
        // A noisy knot: the run test's three rungs of 5 come after a start of 1, 1.
        let l = ladder(&[Some(1), Some(1), Some(5), Some(8), Some(5), Some(1), Some(1)]);
        assert_eq!(unbridged_rung(&l, 2), 0);
        // A start that falls to the run (sampling tunnels, or holes closing) is not bridging.
        let l = ladder(&[Some(4), Some(4), Some(3), Some(3), Some(3)]);
        assert_eq!(unbridged_rung(&l, 2), 2);
        // A start that does not agree with its next rung says nothing.
        let l = ladder(&[Some(0), Some(1), Some(2), Some(2), Some(2)]);
        assert_eq!(unbridged_rung(&l, 2), 2);
        // Pieces that differ: a part still apart at the start.
        let mut l = ladder(&[Some(0), Some(0), Some(1), Some(1), Some(1)]);
        l[0].components = 2;
        l[1].components = 2;
        assert_eq!(unbridged_rung(&l, 2), 2);
    }

    #[test]
    fn a_leaking_start_or_a_rising_curve_keeps_the_run() {
        // The first enclosing rungs disagree (sampling tunnels still open).
        let l = ladder(&[None, Some(68), Some(16), Some(2), Some(2), Some(2)]);
        assert_eq!(first_enclosing_rung(&l, 3), 3);
        // A rung with more tunnels between them (strands touching): not only closing holes.
        let l = ladder(&[None, Some(2), Some(2), Some(3), Some(1), Some(1), Some(1)]);
        assert_eq!(first_enclosing_rung(&l, 4), 4);
        // An open rung between them.
        let l = ladder(&[None, Some(2), Some(2), None, Some(1), Some(1), Some(1)]);
        assert_eq!(first_enclosing_rung(&l, 4), 4);
        // Pieces that disagree (one of two objects still leaking).
        let mut l = ladder(&[None, Some(0), Some(0), Some(0), Some(0)]);
        l[1].components = 2;
        assert_eq!(first_enclosing_rung(&l, 2), 2);
        // Nothing before the run.
        let l = ladder(&[None, Some(1), Some(1), Some(1)]);
        assert_eq!(first_enclosing_rung(&l, 1), 1);
        // Enclosing from the ladder's first rung: no leak seen, so no early rung.
        let l = ladder(&[Some(4), Some(4), Some(3), Some(3), Some(3)]);
        assert_eq!(first_enclosing_rung(&l, 2), 2);
    }
}
