//! relnav-wire: the versioned byte format of the relnav bus, shared by the estimator
//! process (Rust) and the simulator (Python, through `relnav._relnav`), so that there is
//! exactly one encoder and one decoder.
//!
//! Every message is a fixed-layout little-endian record behind an 8-byte header
//! (`b"RN"`, version, kind, body length); `docs/wire.md` gives the byte layout, units,
//! frames and the quaternion order. This crate does no I/O. Decoding untrusted bytes never
//! panics: every malformed input is a [`WireError`] naming what was wrong. Checks that need
//! the history of a stream (time going backwards, sequence gaps) live in
//! [`StreamValidator`].
#![deny(missing_docs)]

/// Little-endian writer/reader and the shared field checks.
mod codec;
/// Decode errors and their stable reason codes.
mod error;
/// The message types and their layouts.
mod messages;
/// Target ids (key-safe names).
mod target;
/// Per-stream checks: time order and sequence gaps.
mod validator;

pub use error::{Reason, WireError, REASON_COUNT, REASON_NAMES};
pub use messages::{
    field_offsets, CameraPose, Configure, EndOfRun, Estimate, FilterKind, InitMode, MeanPropagation, Message, RmekfNoise,
    RunPhase, Status, ATTITUDE_VARIANCE_MAX_RAD2, P0_VARIANCE_MAX, POSE_POSITION_VARIANCE_MAX_M2,
};
pub use target::{TargetId, TARGET_FIELD_LEN, TARGET_MAX_LEN};
pub use validator::{StreamLimits, StreamStep, StreamValidator};

use codec::Reader;

/// The first two bytes of every message.
pub const MAGIC: [u8; 2] = *b"RN";
/// The wire version this crate encodes and the only one it decodes.
pub const VERSION: u8 = 4;
/// Header length: magic (2), version (1), kind (1), body length (u32 LE).
pub const HEADER_LEN: usize = 8;
/// The longest message of any kind (a configuration): a payload longer than this is no
/// message, and a receiver may drop it without reading it.
pub const MAX_MESSAGE_LEN: usize = HEADER_LEN + messages::MAX_BODY;

/// Message kinds (the header's fourth byte).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Kind {
    /// [`CameraPose`], code 1.
    CameraPose,
    /// [`Estimate`], code 2.
    Estimate,
    /// [`Configure`], code 3.
    Configure,
    /// [`EndOfRun`], code 4.
    EndOfRun,
    /// [`Status`], code 5.
    Status,
}

impl Kind {
    /// Every kind, in code order.
    pub const ALL: [Kind; 5] = [Kind::CameraPose, Kind::Estimate, Kind::Configure, Kind::EndOfRun, Kind::Status];

    /// The header's kind byte.
    pub fn code(self) -> u8 {
        match self {
            Self::CameraPose => 1,
            Self::Estimate => 2,
            Self::Configure => 3,
            Self::EndOfRun => 4,
            Self::Status => 5,
        }
    }

    /// Kind from its byte.
    pub fn from_code(c: u8) -> Result<Self, WireError> {
        match c {
            1 => Ok(Self::CameraPose),
            2 => Ok(Self::Estimate),
            3 => Ok(Self::Configure),
            4 => Ok(Self::EndOfRun),
            5 => Ok(Self::Status),
            found => Err(WireError::UnknownKind { found }),
        }
    }

    /// Snake-case name, as in `docs/wire.md`.
    pub fn name(self) -> &'static str {
        match self {
            Self::CameraPose => "camera_pose",
            Self::Estimate => "estimate",
            Self::Configure => "configure",
            Self::EndOfRun => "end_of_run",
            Self::Status => "status",
        }
    }

    /// Body length (bytes after the header) of this kind's layout.
    pub fn body_len(self) -> usize {
        match self {
            Self::CameraPose => messages::CAMERA_POSE_BODY,
            Self::Estimate => messages::ESTIMATE_BODY,
            Self::Configure => messages::CONFIGURE_BODY,
            Self::EndOfRun => messages::END_OF_RUN_BODY,
            Self::Status => messages::STATUS_BODY,
        }
    }

    /// Whole message length, header included.
    pub fn message_len(self) -> usize {
        HEADER_LEN + self.body_len()
    }
}

/// Read and check the header: magic, version, kind, declared length against the kind's
/// layout and against the payload's size. Returns the kind.
pub fn peek_kind(bytes: &[u8]) -> Result<Kind, WireError> {
    if bytes.len() < HEADER_LEN {
        return Err(WireError::Truncated { needed: HEADER_LEN, got: bytes.len() });
    }
    if bytes[0..2] != MAGIC {
        return Err(WireError::BadMagic { found: [bytes[0], bytes[1]] });
    }
    if bytes[2] != VERSION {
        return Err(WireError::UnsupportedVersion { found: bytes[2], supported: VERSION });
    }
    let kind = Kind::from_code(bytes[3])?;
    let declared = u32::from_le_bytes([bytes[4], bytes[5], bytes[6], bytes[7]]) as usize;
    let expected = kind.body_len();
    if declared != expected {
        return Err(WireError::WrongLength { kind: kind.name(), expected, got: declared });
    }
    let total = HEADER_LEN + expected;
    if bytes.len() < total {
        return Err(WireError::Truncated { needed: total, got: bytes.len() });
    }
    if bytes.len() > total {
        return Err(WireError::WrongLength { kind: kind.name(), expected: total, got: bytes.len() });
    }
    Ok(kind)
}

/// Decode and validate one message (everything but the per-stream checks of
/// [`StreamValidator`]).
pub fn decode(bytes: &[u8]) -> Result<Message, WireError> {
    let kind = peek_kind(bytes)?;
    let mut r = Reader::new(&bytes[HEADER_LEN..]);
    Ok(match kind {
        Kind::CameraPose => Message::CameraPose(CameraPose::read_body(&mut r)?),
        Kind::Estimate => Message::Estimate(Estimate::read_body(&mut r)?),
        Kind::Configure => Message::Configure(Configure::read_body(&mut r)?),
        Kind::EndOfRun => Message::EndOfRun(EndOfRun::read_body(&mut r)?),
        Kind::Status => Message::Status(Status::read_body(&mut r)?),
    })
}
