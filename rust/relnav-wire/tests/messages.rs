//! Round trips, layout, and one test per malformed-input class.

mod common;

use common::*;
use relnav_wire::*;

fn put_f64(bytes: &mut [u8], offset: usize, v: f64) {
    bytes[offset..offset + 8].copy_from_slice(&v.to_le_bytes());
}

fn offset_of(kind: Kind, field: &str) -> usize {
    field_offsets(kind).iter().find(|f| f.0 == field).unwrap_or_else(|| panic!("no field {field}")).1
}

#[test]
fn every_kind_round_trips_bit_for_bit() {
    for m in all_messages() {
        let bytes = m.encode();
        assert_eq!(bytes.len(), m.kind().message_len(), "{:?} length", m.kind());
        let back = decode(&bytes).unwrap_or_else(|e| panic!("{:?} failed to decode: {e}", m.kind()));
        assert_eq!(back, m);
        // Floats travel as their bit patterns (-0.0 and subnormals included).
        assert_eq!(back.encode(), bytes, "{:?} re-encodes to the same bytes", m.kind());
    }
    let Message::CameraPose(p) = decode(&pose().encode()).unwrap() else { panic!("kind") };
    assert!(p.r_m[1].is_sign_negative() && p.r_m[1] == 0.0, "-0.0 survives");
    assert_eq!(p.r_m[2].to_bits(), 2.5e-310_f64.to_bits(), "subnormal survives");
}

#[test]
fn layout_table_is_contiguous_and_matches_the_encoder() {
    for kind in Kind::ALL {
        let fields = field_offsets(kind);
        let mut at = HEADER_LEN;
        for (name, off, len) in fields {
            assert_eq!(*off, at, "{kind:?}.{name} should start at {at}, table says {off}");
            at += len;
        }
        assert_eq!(at, kind.message_len(), "{kind:?}: table covers {at} bytes of {}", kind.message_len());
    }
    assert_eq!(Kind::CameraPose.message_len(), 456);
    assert_eq!(Kind::Estimate.message_len(), 1368);
    assert_eq!(Kind::Configure.message_len(), 1592);
    assert_eq!(Kind::EndOfRun.message_len(), 64);
    assert_eq!(Kind::Status.message_len(), 384);
}

/// Writing NaN or ±inf into any float field is refused, and the error names that field.
#[test]
fn non_finite_numbers_name_their_field() {
    let float_fields: &[(Kind, &str, usize)] = &[
        (Kind::CameraPose, "t_s", 1),
        (Kind::CameraPose, "r_m", 3),
        (Kind::CameraPose, "q_obs_from_body", 4),
        (Kind::CameraPose, "cov_6x6", 36),
        (Kind::CameraPose, "force_body_n", 3),
        (Kind::CameraPose, "torque_body_nm", 3),
        (Kind::Estimate, "t_s", 1),
        (Kind::Estimate, "state", 13),
        (Kind::Estimate, "cov_12x12", 144),
        (Kind::Estimate, "nis", 1),
        (Kind::Configure, "mass_kg", 1),
        (Kind::Configure, "inertia_kg_m2", 9),
        (Kind::Configure, "force_psd_n2_s", 9),
        (Kind::Configure, "torque_psd_n2m2_s", 9),
        (Kind::Configure, "gate_probability", 1),
        (Kind::Configure, "max_substep_s", 1),
        (Kind::Configure, "t0_s", 1),
        (Kind::Configure, "x0", 13),
        (Kind::Configure, "p0_12x12", 144),
    ];
    for &(kind, field, n) in float_fields {
        let good = all_messages().into_iter().find(|m| m.kind() == kind).unwrap().encode();
        for index in [0, n - 1] {
            for bad in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY] {
                let mut b = good.clone();
                put_f64(&mut b, offset_of(kind, field) + 8 * index, bad);
                match decode(&b) {
                    Err(WireError::NonFinite { field: f, index: i, value }) => {
                        assert_eq!((f, i), (field, index), "{kind:?}: wrong field named");
                        assert!(value.is_nan() == bad.is_nan(), "value reported");
                        let msg = WireError::NonFinite { field: f, index: i, value }.to_string();
                        assert!(msg.contains(field), "message names the field: {msg}");
                    }
                    other => panic!("{kind:?}.{field}[{index}] = {bad}: expected NonFinite, got {other:?}"),
                }
            }
        }
    }
}

#[test]
fn truncation_at_every_length_is_typed() {
    for m in all_messages() {
        let b = m.encode();
        for len in 0..b.len() {
            match decode(&b[..len]) {
                Err(WireError::Truncated { needed, got }) => {
                    assert_eq!(got, len);
                    assert!(needed > len, "needed {needed} should exceed {len}");
                }
                other => panic!("{:?} cut to {len} bytes: expected Truncated, got {other:?}", m.kind()),
            }
        }
    }
}

#[test]
fn wrong_lengths_and_headers_are_typed() {
    let good = pose().encode();
    // One byte too many.
    let mut long = good.clone();
    long.push(0);
    assert_eq!(decode(&long), Err(WireError::WrongLength { kind: "camera_pose", expected: 456, got: 457 }));
    // The header declares another body length.
    let mut declared = good.clone();
    declared[4..8].copy_from_slice(&449u32.to_le_bytes());
    assert_eq!(decode(&declared), Err(WireError::WrongLength { kind: "camera_pose", expected: 448, got: 449 }));
    // A body of the right size for another kind: the header says pose, the bytes say status.
    let mut as_status = status().encode();
    as_status[3] = Kind::CameraPose.code();
    assert!(matches!(decode(&as_status), Err(WireError::WrongLength { .. })));
    // Version, magic, kind.
    for old_or_new in [1, 2, 3, 5] {
        let mut v = good.clone();
        v[2] = old_or_new;
        assert_eq!(decode(&v), Err(WireError::UnsupportedVersion { found: old_or_new, supported: 4 }));
    }
    let mut magic = good.clone();
    magic[0] = b'X';
    assert!(matches!(decode(&magic), Err(WireError::BadMagic { found: [b'X', b'N'] })));
    let mut kind = good.clone();
    kind[3] = 99;
    assert_eq!(decode(&kind), Err(WireError::UnknownKind { found: 99 }));
    // Asking for a pose and getting an estimate.
    assert_eq!(
        CameraPose::decode(&estimate().encode()),
        Err(WireError::UnexpectedKind { expected: "camera_pose", got: "estimate" })
    );
}

#[test]
fn quaternions_must_be_nonzero_and_unit() {
    let off = offset_of(Kind::CameraPose, "q_obs_from_body");
    let mut zero = pose().encode();
    for i in 0..4 {
        put_f64(&mut zero, off + 8 * i, 0.0);
    }
    assert_eq!(decode(&zero), Err(WireError::ZeroQuaternion { field: "q_obs_from_body" }));
    let mut long = pose().encode();
    let p = pose();
    put_f64(&mut long, off, p.q_obs_from_body[0] * 1.001);
    match decode(&long) {
        Err(WireError::QuaternionNotUnit { field: "q_obs_from_body", norm }) => {
            assert!((norm - 1.0).abs() > 1e-6 && (norm - 1.0).abs() < 1e-3, "norm {norm}")
        }
        other => panic!("expected QuaternionNotUnit, got {other:?}"),
    }
    // Within 1e-6 of unit is accepted (a float32 camera pipeline can land there).
    let mut near = pose().encode();
    put_f64(&mut near, off, p.q_obs_from_body[0] * (1.0 + 1e-8));
    assert!(decode(&near).is_ok());
    // The state quaternion of an estimate and the x0 of a configuration are checked too.
    let mut est = estimate().encode();
    put_f64(&mut est, offset_of(Kind::Estimate, "state") + 6 * 8, 3.0);
    assert!(matches!(decode(&est), Err(WireError::QuaternionNotUnit { field: "state", .. })));
}

#[test]
fn covariances_must_be_symmetric_positive_definite() {
    let off = offset_of(Kind::CameraPose, "cov_6x6");
    let mut asym = pose().encode();
    put_f64(&mut asym, off + 8 * (2 * 6 + 4), 5e-5);
    assert!(matches!(decode(&asym), Err(WireError::NotSymmetric { field: "cov_6x6", row: 2, col: 4, .. })));
    let mut neg = pose().encode();
    put_f64(&mut neg, off + 8 * (3 * 6 + 3), -1e-4);
    assert!(matches!(decode(&neg), Err(WireError::NotPositiveDefinite { field: "cov_6x6", pivot: 3, .. })));
    // Indefinite although every diagonal element is positive.
    let mut indef = pose().encode();
    put_f64(&mut indef, off + 8, 1e-3);
    put_f64(&mut indef, off + 8 * 6, 1e-3);
    assert!(matches!(decode(&indef), Err(WireError::NotPositiveDefinite { field: "cov_6x6", pivot: 1, .. })));
    // Configure: inertia and P0.
    let mut c = configure().encode();
    put_f64(&mut c, offset_of(Kind::Configure, "inertia_kg_m2"), -0.023);
    assert!(matches!(decode(&c), Err(WireError::NotPositiveDefinite { field: "inertia_kg_m2", .. })));
    let mut c = configure().encode();
    put_f64(&mut c, offset_of(Kind::Configure, "p0_12x12") + 8 * 13, 0.0);
    assert!(matches!(decode(&c), Err(WireError::NotPositiveDefinite { field: "p0_12x12", pivot: 1, .. })));
}

#[test]
fn configuration_ranges_and_enums() {
    let base = configure();
    let cases: Vec<(Configure, &str)> = vec![
        (Configure { mass_kg: 0.0, ..base }, "mass_kg"),
        (Configure { max_substep_s: -0.01, ..base }, "max_substep_s"),
        (Configure { gate_probability: 1.0, ..base }, "gate_probability"),
        (Configure { gate_probability: -0.5, ..base }, "gate_probability"),
    ];
    for (c, field) in cases {
        match decode(&c.encode()) {
            Err(WireError::OutOfRange { field: f, .. }) => assert_eq!(f, field),
            other => panic!("{field}: expected OutOfRange, got {other:?}"),
        }
    }
    let mut psd = base;
    psd.torque_psd_n2m2_s[4] = -1e-10;
    assert!(matches!(decode(&psd.encode()), Err(WireError::NotPositiveDefinite { field: "torque_psd_n2m2_s", .. })));
    // A zero PSD (no process noise) is allowed.
    assert!(decode(&Configure { force_psd_n2_s: [0.0; 9], ..base }.encode()).is_ok());
    let mut b = base.encode();
    b[offset_of(Kind::Configure, "filters")] = 0;
    assert!(matches!(decode(&b), Err(WireError::BadEnum { field: "filters", value: 0 })));
    let mut b = base.encode();
    b[offset_of(Kind::Configure, "init")] = 7;
    assert!(matches!(decode(&b), Err(WireError::BadEnum { field: "init", value: 7 })));
    let mut b = base.encode();
    b[offset_of(Kind::Configure, "mean_propagation")] = 2;
    assert!(matches!(decode(&b), Err(WireError::BadEnum { field: "mean_propagation", value: 2 })));
    // the configure's last reserved bytes carry history_len (version 4): any u16 decodes
    // (the estimator holds it to its cap)
    for h in [0u16, 1, 64, u16::MAX] {
        let c = Configure { history_len: h, ..base };
        assert_eq!(Configure::decode(&c.encode()).unwrap().history_len, h);
    }
    // version 3: the robust MEKF's bit and settings
    let mut b = base.encode();
    b[offset_of(Kind::Configure, "filters")] = 8;
    assert!(matches!(decode(&b), Err(WireError::BadEnum { field: "filters", value: 8 })));
    for n in [0u8, 101] {
        let mut b = base.encode();
        b[offset_of(Kind::Configure, "rmekf_max_iterations")] = n;
        assert!(matches!(decode(&b), Err(WireError::BadEnum { field: "rmekf_max_iterations", .. })), "{n}");
    }
    let mut b = base.encode();
    b[offset_of(Kind::Configure, "rmekf_r_is_covariance")] = 2;
    assert!(matches!(decode(&b), Err(WireError::BadEnum { field: "rmekf_r_is_covariance", value: 2 })));
    for (dof, tol) in [(0.0, 1e-3), (-1.0, 1e-3), (4.0, 0.0), (4.0, 1.0)] {
        let field = if dof <= 0.0 { "rmekf_dof" } else { "rmekf_tolerance" };
        match decode(&Configure { rmekf_dof: dof, rmekf_tolerance: tol, ..base }.encode()) {
            Err(WireError::OutOfRange { field: f, .. }) => assert_eq!(f, field),
            other => panic!("{dof}, {tol}: {other:?}"),
        }
    }
    let c = Configure {
        filters: 4,
        rmekf_dof: 2.5,
        rmekf_r_is_covariance: true,
        rmekf_max_iterations: 100,
        rmekf_tolerance: 0.5,
        ..base
    };
    assert_eq!(Configure::decode(&c.encode()).unwrap(), c);
    assert!(c.runs(FilterKind::Rmekf) && !c.runs(FilterKind::Mekf));
    // version 4: the robust MEKF's noise model, its code and the mixture's two numbers,
    // checked whatever the model
    let mut b = base.encode();
    b[offset_of(Kind::Configure, "rmekf_noise")] = 2;
    assert!(matches!(decode(&b), Err(WireError::BadEnum { field: "rmekf_noise", value: 2 })));
    for noise in [RmekfNoise::StudentT, RmekfNoise::Mixture] {
        for (rate, factor, field) in [
            (-0.01, 5.0, "rmekf_outlier_rate"),
            (1.0, 5.0, "rmekf_outlier_rate"),
            (0.1, 1.0, "rmekf_outlier_factor"),
            (0.1, 0.5, "rmekf_outlier_factor"),
            (0.1, -3.0, "rmekf_outlier_factor"),
        ] {
            let bad = Configure { rmekf_noise: noise, rmekf_outlier_rate: rate, rmekf_outlier_factor: factor, ..base };
            match decode(&bad.encode()) {
                Err(WireError::OutOfRange { field: f, .. }) => assert_eq!(f, field, "{noise:?} {rate} {factor}"),
                other => panic!("{noise:?} {rate} {factor}: {other:?}"),
            }
        }
        for (rate, factor, field) in [(f64::NAN, 5.0, "rmekf_outlier_rate"), (0.1, f64::INFINITY, "rmekf_outlier_factor")] {
            let bad = Configure { rmekf_noise: noise, rmekf_outlier_rate: rate, rmekf_outlier_factor: factor, ..base };
            assert!(matches!(decode(&bad.encode()), Err(WireError::NonFinite { field: f, .. }) if f == field), "{rate} {factor}");
        }
    }
    for (noise, rate, factor) in [(RmekfNoise::Mixture, 0.0, 1.0 + 1e-12), (RmekfNoise::StudentT, 0.999, 1e6)] {
        let ok = Configure { rmekf_noise: noise, rmekf_outlier_rate: rate, rmekf_outlier_factor: factor, ..base };
        assert_eq!(Configure::decode(&ok.encode()).unwrap(), ok);
    }
    let mut b = estimate().encode();
    b[offset_of(Kind::Estimate, "filter")] = 3;
    assert!(matches!(decode(&b), Err(WireError::BadEnum { field: "filter", value: 3 })));
    let mut b = end_of_run().encode();
    b[offset_of(Kind::EndOfRun, "flags")] = 2;
    assert!(matches!(decode(&b), Err(WireError::BadEnum { field: "flags", value: 2 })));
    // version 2's flags: the pose's frame bit, the estimate's five bits (seven in version 4); nothing else
    let mut b = pose().encode();
    b[offset_of(Kind::CameraPose, "flags")] = 2;
    assert!(matches!(decode(&b), Err(WireError::BadEnum { field: "flags", value: 2 })));
    let mut b = pose().encode();
    b[offset_of(Kind::CameraPose, "reserved") + 3] = 1;
    assert!(matches!(decode(&b), Err(WireError::BadEnum { field: "reserved", value: 1 })));
    let mut b = estimate().encode();
    b[offset_of(Kind::Estimate, "flags")] = 0b1000_0000;
    assert!(matches!(decode(&b), Err(WireError::BadEnum { field: "flags", value: 128 })));
    // version 4: bit 5 revision, bit 6 late
    for (bit, what) in [(5, "revision"), (6, "late")] {
        let mut b = estimate().encode();
        b[offset_of(Kind::Estimate, "flags")] = 1 << bit;
        let e = Estimate::decode(&b).unwrap();
        assert_eq!((e.revision, e.late, e.accepted), (bit == 5, bit == 6, false), "{what}");
    }
    for (bit, what) in [(3, "reinitialised"), (4, "filter_lost")] {
        let mut b = estimate().encode();
        b[offset_of(Kind::Estimate, "flags")] = 1 << bit;
        let e = Estimate::decode(&b).unwrap();
        assert_eq!((e.reinitialised, e.filter_lost), (bit == 3, bit == 4), "{what}");
    }
    let mut b = pose().encode();
    b[offset_of(Kind::CameraPose, "flags")] = 0;
    assert!(!CameraPose::decode(&b).unwrap().cov_observer_frame);
}

#[test]
fn target_ids_are_key_safe() {
    assert!(TargetId::new("spheres_01-a").is_ok());
    assert!(TargetId::new(&"x".repeat(31)).is_ok());
    for bad in ["", "a/b", "a*", "$x", "é", &"x".repeat(32)] {
        assert!(matches!(TargetId::new(bad), Err(WireError::BadTarget { .. })), "{bad:?} should be refused");
    }
    let off = offset_of(Kind::CameraPose, "target");
    let mut b = pose().encode();
    b[off] = 40;
    assert_eq!(decode(&b), Err(WireError::BadTarget { reason: "length byte above 31" }));
    let mut b = pose().encode();
    b[off + 1 + 20] = b'x';
    assert_eq!(decode(&b), Err(WireError::BadTarget { reason: "non-zero padding" }));
    let mut b = pose().encode();
    b[off + 1] = b'/';
    assert!(matches!(decode(&b), Err(WireError::BadTarget { .. })));
    let mut b = pose().encode();
    b[off] = 0;
    for x in &mut b[off + 1..off + 32] {
        *x = 0;
    }
    assert_eq!(decode(&b), Err(WireError::BadTarget { reason: "empty" }));
}

#[test]
fn stream_validator_orders_time_and_counts_gaps() {
    let mut v = StreamValidator::new();
    let p = |seq: u64, t_s: f64| CameraPose { seq, t_s, ..pose() };
    assert_eq!(v.accept(&p(0, 0.0)), Ok(StreamStep { lost: 0 }));
    assert_eq!(v.accept(&p(1, 0.01)), Ok(StreamStep { lost: 0 }));
    assert_eq!(v.accept(&p(4, 0.04)), Ok(StreamStep { lost: 2 }));
    // Time going backwards, or standing still, with a fresh sequence number.
    assert_eq!(v.accept(&p(5, 0.03)), Err(WireError::TimeWentBackwards { t_s: 0.03, last_t_s: 0.04 }));
    assert_eq!(v.accept(&p(5, 0.04)), Err(WireError::TimeWentBackwards { t_s: 0.04, last_t_s: 0.04 }));
    // Duplicate and reordered sequence numbers.
    assert_eq!(v.accept(&p(4, 0.05)), Err(WireError::SequenceNotIncreasing { seq: 4, last_seq: 4 }));
    assert_eq!(v.accept(&p(2, 0.05)), Err(WireError::SequenceNotIncreasing { seq: 2, last_seq: 4 }));
    // Refused poses left the stream where it was.
    assert_eq!(v.last(), Some((4, 0.04)));
    assert_eq!(v.accept(&p(5, 0.05)), Ok(StreamStep { lost: 0 }));
    // A stream whose first pose is not seq 0 has lost the ones before it.
    assert_eq!(StreamValidator::new().accept(&p(3, 1.0)), Ok(StreamStep { lost: 3 }));
    let msg = WireError::TimeWentBackwards { t_s: 0.03, last_t_s: 0.04 }.to_string();
    assert!(msg.contains("0.03") && msg.contains("0.04"), "message names both times: {msg}");
}

/// The bounds of a stream: a sequence number may skip at most `max_skip` numbers (the first
/// one counted from −1), an image time may be at most `max_gap_s` after the last accepted
/// one (or `t0_s`); neither refusal moves the stream, so the next good pose is taken.
#[test]
fn stream_bounds_refuse_jumps_and_gaps_without_locking_the_stream() {
    let limits = StreamLimits { max_skip: 100, max_gap_s: 60.0 };
    let p = |seq: u64, t_s: f64| CameraPose { seq, t_s, ..pose() };
    let mut v = StreamValidator::with_limits(limits, Some(0.0));
    assert!(matches!(v.check_sequence(&p(101, 0.01)), Err(WireError::SequenceJump { skipped: 101, after: None, .. })));
    assert_eq!(v.accept(&p(0, 0.0)), Ok(StreamStep { lost: 0 }), "t_s = t0_s is allowed for the first pose");
    assert_eq!(v.accept(&p(1, 0.01)), Ok(StreamStep { lost: 0 }));
    let e = v.accept(&p(u64::MAX, 0.02)).unwrap_err();
    assert_eq!((e.code(), e.reason()), (Reason::SequenceJump.code(), "sequence_jump"));
    let e = v.accept(&p(2, 1e4)).unwrap_err();
    assert!(matches!(e, WireError::GapTooLong { gap_s, .. } if (gap_s - (1e4 - 0.01)).abs() < 1e-9), "{e:?}");
    assert_eq!(e.reason(), "gap_too_long");
    // not locked out: the next good pose is judged against the last good one
    assert_eq!(v.accept(&p(2, 0.02)), Ok(StreamStep { lost: 0 }));
    assert_eq!(v.accept(&p(3, 60.02)), Ok(StreamStep { lost: 0 }), "exactly max_gap_s is allowed");
    // a run started at t0_s refuses an earlier first image
    let v0 = StreamValidator::with_limits(limits, Some(5.0));
    assert_eq!(v0.check_time(&p(0, 4.0)), Err(WireError::TimeWentBackwards { t_s: 4.0, last_t_s: 5.0 }));
    assert!(matches!(v0.check_time(&p(0, 65.5)), Err(WireError::GapTooLong { .. })));
    // without t0_s the first pose starts the clock wherever it is
    assert_eq!(StreamValidator::with_limits(limits, None).check_time(&p(0, 1e9)), Ok(0.0));
}

/// A stream taking late poses: a time at or before the newest passes (the history decides),
/// the sequence is checked as before (a duplicate or replay is refused), the stream's time
/// stays the newest, a far-future time is still refused and moves nothing, and nothing
/// before a given start's `t0_s` passes.
#[test]
fn a_stream_taking_late_poses_keeps_its_sequence_and_its_newest_time() {
    let limits = StreamLimits { max_skip: 100, max_gap_s: 60.0 };
    let p = |seq: u64, t_s: f64| CameraPose { seq, t_s, ..pose() };
    let mut v = StreamValidator::with_limits(limits, Some(0.0)).taking_late();
    for k in 0..5 {
        v.accept(&p(k, 0.01 * (k + 1) as f64)).unwrap();
    }
    assert!(v.is_late(&p(5, 0.02)) && v.is_late(&p(5, 0.05)) && !v.is_late(&p(5, 0.06)));
    assert_eq!(v.accept(&p(5, 0.015)), Ok(StreamStep { lost: 0 }), "late");
    assert_eq!(v.last(), Some((5, 0.05)), "a late pose does not move the stream's time back");
    assert_eq!(v.accept(&p(5, 0.03)), Err(WireError::SequenceNotIncreasing { seq: 5, last_seq: 5 }), "replay");
    assert_eq!(v.accept(&p(3, 0.03)), Err(WireError::SequenceNotIncreasing { seq: 3, last_seq: 5 }));
    assert_eq!(v.accept(&p(6, -0.5)), Err(WireError::TimeWentBackwards { t_s: -0.5, last_t_s: 0.0 }), "before t0_s");
    assert!(matches!(v.accept(&p(7, 1e6)), Err(WireError::GapTooLong { .. })), "far future");
    assert_eq!(v.last(), Some((5, 0.05)));
    assert_eq!(v.accept(&p(8, 0.06)), Ok(StreamStep { lost: 2 }));
    assert_eq!(v.last(), Some((8, 0.06)));
    // without taking_late, the same late pose is refused as before
    let mut strict = StreamValidator::with_limits(limits, None);
    strict.accept(&p(0, 0.05)).unwrap();
    assert_eq!(strict.accept(&p(1, 0.04)), Err(WireError::TimeWentBackwards { t_s: 0.04, last_t_s: 0.05 }));
}

/// A gap is counted once: the pose after it is seen (the highest sequence number moves
/// up) even if it is refused afterwards, so the pose after that counts nothing again; a
/// refused pose's number may still be used by the next good one.
#[test]
fn a_gap_is_counted_once_when_the_pose_after_it_is_refused() {
    let p = |seq: u64, t_s: f64| CameraPose { seq, t_s, ..pose() };
    let mut v = StreamValidator::with_limits(StreamLimits { max_skip: 1000, max_gap_s: 60.0 }, None);
    for k in 0..10 {
        v.accept(&p(k, 0.01 * k as f64)).unwrap();
    }
    // seq 10 never arrives; seq 11 passes the sequence check, then fails the time check
    let far = p(11, 1e12);
    assert_eq!(v.check_sequence(&far), Ok(StreamStep { lost: 1 }));
    assert!(v.check_time(&far).is_err());
    assert_eq!(v.accept(&p(12, 0.12)), Ok(StreamStep { lost: 0 }), "the gap at 10 is not counted again");
    assert_eq!(v.highest_seen(), Some(12));
    // the next number of a refused pose (a bad timestamp) is still free for the real pose
    assert_eq!(v.check_sequence(&p(13, 0.05)), Ok(StreamStep { lost: 0 }));
    assert_eq!(v.accept(&p(13, 0.13)), Ok(StreamStep { lost: 0 }));
}

#[test]
fn reason_codes_are_distinct_and_named() {
    let samples = [
        WireError::Truncated { needed: 8, got: 0 },
        WireError::BadMagic { found: [0, 0] },
        WireError::UnsupportedVersion { found: 0, supported: 1 },
        WireError::UnknownKind { found: 0 },
        WireError::WrongLength { kind: "x", expected: 1, got: 2 },
        WireError::UnexpectedKind { expected: "a", got: "b" },
        WireError::BadTarget { reason: "empty" },
        WireError::NonFinite { field: "f", index: 0, value: f64::NAN },
        WireError::ZeroQuaternion { field: "q" },
        WireError::QuaternionNotUnit { field: "q", norm: 2.0 },
        WireError::NotSymmetric { field: "c", row: 0, col: 1, asymmetry: 1.0 },
        WireError::NotPositiveDefinite { field: "c", pivot: 0, value: -1.0 },
        WireError::OutOfRange { field: "m", allowed: "> 0", value: 0.0 },
        WireError::TimeWentBackwards { t_s: 0.0, last_t_s: 1.0 },
        WireError::SequenceJump { seq: 9, after: Some(1), skipped: 7, max_skip: 3 },
        WireError::GapTooLong { t_s: 100.0, from_s: 0.0, gap_s: 100.0, max_gap_s: 60.0 },
        WireError::CovarianceOutOfRange { field: "c", index: 0, value: 1e9, limit: 1e6 },
    ];
    let mut seen = std::collections::HashSet::new();
    for e in samples {
        assert!(e.code() > 0 && e.code() < REASON_COUNT, "{e:?} code {}", e.code());
        assert!(seen.insert(e.code()), "{e:?} shares code {}", e.code());
        assert_eq!(e.reason(), REASON_NAMES[e.code()]);
    }
    // every reason has its own code and name, and the names are unique
    for (i, r) in Reason::ALL.iter().enumerate() {
        assert_eq!(r.code(), i + 1);
        assert_eq!(Reason::from_code(r.code()), Some(*r));
        assert_ne!(r.name(), "unused");
    }
    assert_eq!(Reason::from_code(0), None);
    assert_eq!(Reason::from_code(Reason::ALL.len() + 1), None);
    let names: std::collections::HashSet<_> = REASON_NAMES.iter().filter(|n| **n != "unused").collect();
    assert_eq!(names.len(), Reason::ALL.len());
}

/// Covariances beyond their physical range are refused with their own reason: a pose's
/// position variance above (1 km)², its attitude variance above π², a `P0` diagonal above
/// its block's bound.
#[test]
fn covariances_beyond_their_physical_range_are_refused() {
    let mut p = pose();
    p.cov_6x6[0] = 2e6;
    let e = decode(&p.encode()).unwrap_err();
    assert_eq!((e.reason(), e.code()), ("covariance_out_of_range", Reason::CovarianceOutOfRange.code()));
    let mut p = pose();
    p.cov_6x6[35] = 10.0;
    assert!(matches!(decode(&p.encode()), Err(WireError::CovarianceOutOfRange { index: 5, .. })));
    let mut p = pose();
    p.cov_6x6 = [0.0; 36];
    for i in 0..6 {
        p.cov_6x6[i * 7] = if i == 3 { 1e-24 } else { 1e-4 }; // tiny variances are a measurement's own business
    }
    assert!(decode(&p.encode()).is_ok());
    let mut c = configure();
    c.p0_12x12[9 * 13] = 2e4; // δω_x: σ above 100 rad/s
    assert!(matches!(decode(&c.encode()), Err(WireError::CovarianceOutOfRange { field: "p0_12x12", index: 9, .. })));
}

/// A refusal status carries its reason's code; an undefined code is refused on decode.
#[test]
fn refusal_statuses_carry_their_reason() {
    let mut s = Status::new(target("t0"), 41, RunPhase::Refused);
    s.reason = Reason::WrongRunId.code() as u8;
    let b = s.encode();
    assert_eq!(b.len(), 384);
    assert_eq!(decode(&b), Ok(Message::Status(s)));
    let off = offset_of(Kind::Status, "reason");
    let mut bad = b.clone();
    bad[off] = REASON_COUNT as u8;
    assert!(matches!(decode(&bad), Err(WireError::BadEnum { field: "reason", .. })));
    assert_eq!(MAX_MESSAGE_LEN, Kind::Configure.message_len());
    assert!(Kind::ALL.iter().all(|k| k.message_len() <= MAX_MESSAGE_LEN));
}
