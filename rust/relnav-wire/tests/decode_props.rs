//! Property tests of the decoder on untrusted bytes (the fuzz target of the issue): it never
//! panics, it refuses or accepts every input with a typed answer, and whatever it accepts is
//! canonical (re-encodes to exactly the same bytes).

mod common;

use common::*;
use proptest::prelude::*;
use relnav_wire::*;

fn valid_encodings() -> Vec<Vec<u8>> {
    all_messages().iter().map(Message::encode).collect()
}

/// Decode must not panic; if it accepts, the bytes must be the canonical encoding.
fn check(bytes: &[u8]) -> Result<(), TestCaseError> {
    let r = std::panic::catch_unwind(|| decode(bytes));
    let r = r.map_err(|_| TestCaseError::fail(format!("decoder panicked on {} bytes", bytes.len())))?;
    if let Ok(m) = r {
        prop_assert_eq!(m.encode(), bytes.to_vec(), "accepted bytes are not canonical");
    }
    Ok(())
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 4000, ..ProptestConfig::default() })]

    /// Arbitrary byte strings, from empty to longer than any message.
    #[test]
    fn arbitrary_bytes_never_panic(bytes in proptest::collection::vec(any::<u8>(), 0..1700)) {
        check(&bytes)?;
    }

    /// A valid header in front of arbitrary bodies of the right length reaches the field checks.
    #[test]
    fn valid_header_random_body(kind_i in 0usize..5, seed in proptest::collection::vec(any::<u8>(), 1584)) {
        let kind = Kind::ALL[kind_i];
        let mut b = valid_encodings()[kind_i][..HEADER_LEN].to_vec();
        b.extend_from_slice(&seed[..kind.body_len()]);
        check(&b)?;
    }

    /// Valid messages with up to 8 random byte overwrites.
    #[test]
    fn mutated_valid_messages(kind_i in 0usize..5, edits in proptest::collection::vec((any::<u16>(), any::<u8>()), 1..8)) {
        let mut b = valid_encodings()[kind_i].clone();
        for (pos, val) in edits {
            let n = b.len();
            b[usize::from(pos) % n] = val;
        }
        check(&b)?;
    }

    /// Valid messages cut short or extended are always refused with a length error.
    #[test]
    fn resized_valid_messages_are_refused(kind_i in 0usize..5, cut in 0usize..1592, extra in proptest::collection::vec(any::<u8>(), 1..16)) {
        let b = &valid_encodings()[kind_i];
        let short = &b[..cut.min(b.len() - 1)];
        let truncated = matches!(decode(short), Err(WireError::Truncated { .. }));
        prop_assert!(truncated, "cut message not refused as truncated");
        let mut long = b.clone();
        long.extend_from_slice(&extra);
        let wrong = matches!(decode(&long), Err(WireError::WrongLength { .. }));
        prop_assert!(wrong, "extended message not refused as wrong length");
    }

    /// Random valid poses round-trip exactly.
    #[test]
    fn random_poses_round_trip(
        seq in any::<u64>(),
        t_s in -1e9f64..1e9,
        r in proptest::array::uniform3(-1e3f64..1e3),
        q in proptest::array::uniform4(-1.0f64..1.0),
        sigma in 1e-6f64..1.0,
        f in proptest::array::uniform3(-1.0f64..1.0),
        tau in proptest::array::uniform3(-1.0f64..1.0),
        observer in any::<bool>(),
    ) {
        prop_assume!(q.iter().map(|c| c * c).sum::<f64>() > 1e-6);
        let mut cov = [0.0; 36];
        cov.copy_from_slice(&spd::<6>(sigma * sigma));
        let p = CameraPose {
            target: target("prop"),
            seq, t_s, r_m: r, q_obs_from_body: unit(q), cov_6x6: cov, force_body_n: f, torque_body_nm: tau,
            cov_observer_frame: observer,
        };
        prop_assert_eq!(CameraPose::decode(&p.encode()), Ok(p));
    }
}
