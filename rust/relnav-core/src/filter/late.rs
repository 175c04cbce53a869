//! Late measurements: a [`Track`](crate::filter::track::Track) with a bounded history, so that a pose whose image time
//! is before the filter's current time (a camera computer that is not real-time, images
//! delivered late and out of order) is filtered exactly as if it had come in order.
//!
//! # Method (buffer and re-filter)
//!
//! [`LateTrack`](crate::filter::late::LateTrack) keeps, for each of the last `capacity` measurements in image-time order,
//! the measurement, its inputs, and the whole track as it was *before* that measurement
//! was processed. A measurement at or after the newest image time is processed as usual
//! ([`Track::process`](crate::filter::track::Track::process)) and appended. A late one (image time before the newest) is
//! inserted in time order: the track is restored from the snapshot of the first entry
//! after it, the late measurement is processed, and then every later entry again, in
//! order, each refreshing its snapshot. Every filter step is a pure function of the track
//! before it and the measurement (the one time path, `docs/filters.md`), so the result,
//! and every estimate at an image time, is bit for bit the one of processing the
//! measurements sorted by image time. Two measurements with the same image time keep
//! their arrival order (the later one goes after), as a stable sort would.
//!
//! Each measurement carries the inputs over the interval *ending* at its image time, as in
//! order; an insertion splits an interval, so inputs that change within it are the
//! caller's to split (the in-order reference gets the same per-measurement inputs).
//!
//! # Bound
//!
//! The history holds at most `capacity` entries; the oldest is dropped when a new one
//! comes, and its estimate is then final. A measurement older than the oldest entry still
//! held (or than the last dropped one) cannot be re-filtered and is refused
//! ([`LateError::TooOld`](crate::filter::late::LateError::TooOld)), leaving everything unchanged. The cost of a late measurement
//! is one step per entry after it (the benchmark `late` in `benches/filters.rs`); memory is
//! `capacity` copies of the track.

use std::collections::VecDeque;

use crate::dynamics::Inputs;
use crate::error::FilterError;
use crate::filter::measurement::Measurement;
use crate::filter::track::{Track, TrackStep};
use crate::filter::Filter;

/// Why a measurement was not taken.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum LateError {
    /// The measurement is older than the history reaches back.
    #[error(
        "image time t = {requested_s} s is older than the late-measurement history reaches (t = {oldest_s} s, \
         {capacity} entries): refused (raise the history length)"
    )]
    TooOld {
        /// Image time of the measurement (s).
        requested_s: f64,
        /// The earliest image time a late measurement may have (s).
        oldest_s: f64,
        /// The history length.
        capacity: usize,
    },
    /// A history of no entries was asked for.
    #[error("the late-measurement history length must be at least 1")]
    ZeroCapacity,
    /// The measurement or its inputs are bad (as for [`Track::process`]).
    #[error(transparent)]
    Filter(#[from] FilterError),
}

/// One measurement in the history.
#[derive(Clone, Debug)]
struct Entry {
    m: Measurement,
    u: Inputs,
    /// The caller's tag (e.g. the row of the image).
    tag: u64,
    /// The track before this measurement was processed.
    before: Track,
    /// What processing it did (the latest time it was processed).
    step: TrackStep,
}

/// What [`LateTrack::process`] did.
#[derive(Clone, Debug, PartialEq)]
pub struct LateStep {
    /// The step of the new measurement itself.
    pub step: TrackStep,
    /// How many later measurements were filtered again (0: it came in order).
    pub refiltered: usize,
}

/// A measurement whose estimate is final (it left the history, or [`LateTrack::drain`]).
#[derive(Clone, Debug)]
pub struct Settled {
    /// The caller's tag.
    pub tag: u64,
    /// Its image time (s).
    pub t_s: f64,
    /// Its last step.
    pub step: TrackStep,
    /// The track right after it (its estimate at its image time).
    pub after: Track,
}

/// A [`Track`] that accepts late measurements (module doc).
#[derive(Debug)]
pub struct LateTrack {
    track: Track,
    history: VecDeque<Entry>,
    capacity: usize,
    /// Image time of the last entry dropped from the history (`−∞` before any).
    dropped_s: f64,
}

impl Clone for LateTrack {
    /// A copy whose history has room for the next insertion (a derived clone would hold
    /// exactly its entries, and the next insertion would move them all to a new buffer).
    fn clone(&self) -> Self {
        let mut history = VecDeque::with_capacity(self.capacity + 1);
        history.extend(self.history.iter().cloned());
        Self { track: self.track.clone(), history, capacity: self.capacity, dropped_s: self.dropped_s }
    }
}

impl LateTrack {
    /// `track` (not yet fed) with a history of `capacity` (≥ 1) measurements.
    pub fn new(track: Track, capacity: usize) -> Result<Self, LateError> {
        if capacity == 0 {
            return Err(LateError::ZeroCapacity);
        }
        Ok(Self { track, history: VecDeque::with_capacity(capacity + 1), capacity, dropped_s: f64::NEG_INFINITY })
    }

    /// The track at the newest image time (the estimate to publish).
    pub fn current(&self) -> &Track {
        &self.track
    }

    /// Image time of the newest measurement (`−∞` before the first).
    pub fn newest_s(&self) -> f64 {
        self.history.back().map_or(self.dropped_s, |e| e.m.t_s)
    }

    /// The history length.
    pub fn capacity(&self) -> usize {
        self.capacity
    }

    /// Take measurement `m` with inputs `u` over the interval ending at its image time.
    /// A measurement leaving the history is returned as [`Settled`] (at most one).
    pub fn process(&mut self, m: &Measurement, u: &Inputs, tag: u64) -> Result<(LateStep, Option<Settled>), LateError> {
        if !m.t_s.is_finite() {
            return Err(FilterError::BadTime(m.t_s).into());
        }
        // the first entry after m (stable: equal times stay in arrival order)
        let at = self.history.partition_point(|e| e.m.t_s <= m.t_s);
        let refiltered = self.history.len() - at;
        if refiltered > 0 && m.t_s < self.dropped_s {
            return Err(self.too_old(m.t_s));
        }
        // work on copies: nothing changes unless every step succeeds
        let mut track = if refiltered == 0 { self.track.clone() } else { self.history[at].before.clone() };
        let before = track.clone();
        let step = track.process(m, u)?;
        let mut redone = Vec::with_capacity(refiltered);
        for e in self.history.range(at..) {
            let b = track.clone();
            let s = track.process(&e.m, &e.u)?;
            redone.push((b, s));
        }
        for (e, (b, s)) in self.history.range_mut(at..).zip(redone) {
            e.before = b;
            e.step = s;
        }
        self.history.insert(at, Entry { m: *m, u: *u, tag, before, step: step.clone() });
        self.track = track;
        let settled = if self.history.len() > self.capacity { self.pop_front() } else { None };
        Ok((LateStep { step, refiltered }, settled))
    }

    /// What [`LateTrack::process`] would do with a measurement at `t_s`, without doing it:
    /// `None` if it comes in order (at or after the newest image time); for a late one, the
    /// time the re-filter predicts from (the estimate before its insertion point) and how many
    /// later measurements it filters again; [`LateError::TooOld`] beyond the history. A caller
    /// bounds the cost of a late measurement with it before paying it.
    pub fn late_span(&self, t_s: f64) -> Result<Option<(f64, usize)>, LateError> {
        let at = self.history.partition_point(|e| e.m.t_s <= t_s);
        let refiltered = self.history.len() - at;
        if refiltered == 0 {
            return Ok(None);
        }
        if t_s < self.dropped_s {
            return Err(self.too_old(t_s));
        }
        let from_s = self.history[at].before.estimate().map_or(t_s, |f| f.time_s().min(t_s));
        Ok(Some((from_s, refiltered)))
    }

    /// The newest `n` measurements of the history (fewer if it holds fewer), oldest first:
    /// `(tag, image time, last step, the track right after it)`, e.g. to publish what a late
    /// measurement changed (it and the `refiltered` after it).
    pub fn newest(&self, n: usize) -> impl Iterator<Item = (u64, f64, &TrackStep, &Track)> {
        let len = self.history.len();
        let first = len - n.min(len);
        (first..len).map(move |i| {
            let e = &self.history[i];
            let after = if i + 1 < len { &self.history[i + 1].before } else { &self.track };
            (e.tag, e.m.t_s, &e.step, after)
        })
    }

    fn too_old(&self, t_s: f64) -> LateError {
        LateError::TooOld { requested_s: t_s, oldest_s: self.dropped_s, capacity: self.capacity }
    }

    fn pop_front(&mut self) -> Option<Settled> {
        let e = self.history.pop_front()?;
        self.dropped_s = e.m.t_s;
        let after = self.history.front().map_or_else(|| self.track.clone(), |n| n.before.clone());
        Some(Settled { tag: e.tag, t_s: e.m.t_s, step: e.step, after })
    }

    /// Every measurement still in the history, oldest first, as [`Settled`] (the run is
    /// over; the history is emptied, the current track kept).
    pub fn drain(&mut self) -> Vec<Settled> {
        let mut out = Vec::with_capacity(self.history.len());
        while let Some(s) = self.pop_front() {
            out.push(s);
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use nalgebra::{Matrix3, Vector3};

    use super::*;
    use crate::attitude::quat_from_rotvec;
    use crate::filter::config::FilterConfig;
    use crate::filter::track::TrackStart;
    use crate::filter::{Filter, FilterKind};
    use crate::testkit::{p0, pose_cov, spheres};

    fn track(kind: FilterKind) -> Track {
        let cfg = FilterConfig::new(spheres(), Matrix3::identity() * 1e-6, Matrix3::identity() * 1e-8).unwrap();
        Track::new(kind, &cfg, TrackStart::FirstMeasurement, &p0(0.01, 0.1, 0.05, 0.1), Vector3::zeros()).unwrap()
    }

    fn meas(k: usize) -> Measurement {
        let t = 0.01 * k as f64;
        let wobble = 1e-3 * ((k * 7919) % 13) as f64;
        let r = Vector3::new(1.0 + 0.01 * t + wobble, -wobble, 0.5 * wobble);
        let q = quat_from_rotvec(&Vector3::new(0.1 + 0.05 * t, wobble, -0.2 * t));
        Measurement::new(t, r, q, pose_cov(0.002, 0.02)).unwrap()
    }

    #[test]
    fn reordered_equals_in_order_bit_for_bit() {
        for kind in FilterKind::ALL {
            let n = 40;
            let mut in_order = LateTrack::new(track(kind), 16).unwrap();
            let mut settled_a = Vec::new();
            for k in 0..n {
                let (_, s) = in_order.process(&meas(k), &Inputs::default(), k as u64).unwrap();
                settled_a.extend(s);
            }
            settled_a.extend(in_order.drain());
            // arrival order: neighbours swapped, and one three back
            let mut order: Vec<usize> = (0..n).collect();
            for k in (0..n - 1).step_by(3) {
                order.swap(k, k + 1);
            }
            order.swap(10, 13);
            let mut late = LateTrack::new(track(kind), 16).unwrap();
            let mut settled_b = Vec::new();
            let mut refiltered = 0;
            for &k in &order {
                let (st, s) = late.process(&meas(k), &Inputs::default(), k as u64).unwrap();
                refiltered += st.refiltered;
                settled_b.extend(s);
            }
            settled_b.extend(late.drain());
            assert!(refiltered > 0);
            assert_eq!((settled_a.len(), settled_b.len()), (n, n));
            for (a, b) in settled_a.iter().zip(&settled_b) {
                assert_eq!(a.tag, b.tag);
                let (fa, fb) = (a.after.estimate().unwrap(), b.after.estimate().unwrap());
                assert_eq!(fa.state(), fb.state(), "{kind} row {}", a.tag);
                assert_eq!(fa.covariance(), fb.covariance());
                assert_eq!(a.step, b.step);
            }
            let (ca, cb) = (in_order.current().estimate().unwrap(), late.current().estimate().unwrap());
            assert_eq!(ca.state(), cb.state());
        }
    }

    #[test]
    fn older_than_the_history_is_refused_and_changes_nothing() {
        let mut lt = LateTrack::new(track(FilterKind::Mekf), 4).unwrap();
        for k in 0..10 {
            lt.process(&meas(k + 1), &Inputs::default(), k as u64).unwrap();
        }
        let before = lt.current().estimate().unwrap().state();
        let err = lt.process(&meas(3), &Inputs::default(), 99).unwrap_err();
        assert!(matches!(err, LateError::TooOld { capacity: 4, .. }), "{err}");
        assert!(err.to_string().contains("older than the late-measurement history"));
        assert_eq!(lt.current().estimate().unwrap().state(), before);
        // within the history: taken after the image of the same time (stable), so only
        // image 10 is filtered again; image 8 again is placed before 9 and 10
        let (st, _) = lt.process(&meas(9), &Inputs::default(), 100).unwrap();
        assert_eq!(st.refiltered, 1);
        let (st, _) = lt.process(&meas(8), &Inputs::default(), 101).unwrap();
        assert_eq!(st.refiltered, 3);
        assert!(matches!(LateTrack::new(track(FilterKind::Mekf), 0), Err(LateError::ZeroCapacity)));
    }

    #[test]
    fn late_span_and_newest_say_what_a_late_measurement_costs_and_changed() {
        let mut lt = LateTrack::new(track(FilterKind::Mekf), 4).unwrap();
        for k in 1..=6 {
            lt.process(&meas(k), &Inputs::default(), k as u64).unwrap();
        }
        // held: images 3..=6 (image 2 was the last dropped)
        assert_eq!(lt.late_span(meas(7).t_s).unwrap(), None);
        assert_eq!(lt.late_span(meas(6).t_s).unwrap(), None, "a tie goes after: in order");
        let (from_s, n) = lt.late_span(0.5 * (meas(4).t_s + meas(5).t_s)).unwrap().unwrap();
        assert_eq!((from_s, n), (meas(4).t_s, 2));
        assert!(matches!(lt.late_span(meas(1).t_s), Err(LateError::TooOld { .. })));
        let tags: Vec<u64> = lt.newest(2).map(|(tag, _, _, _)| tag).collect();
        assert_eq!(tags, vec![5, 6]);
        assert_eq!(lt.newest(99).count(), 4);
        let (_, t_s, _, after) = lt.newest(1).next().unwrap();
        assert_eq!(t_s, meas(6).t_s);
        assert_eq!(after.estimate().unwrap().state(), lt.current().estimate().unwrap().state());
        let (_, _, _, after5) = lt.newest(2).next().unwrap();
        assert_eq!(after5.estimate().unwrap().time_s(), meas(5).t_s);
    }
}
