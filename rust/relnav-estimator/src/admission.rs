//! Admission: what to do with a payload for a target nobody serves yet. Only a valid
//! `Configure` for the key's own target earns a slot (so that junk, however much and for
//! however many target ids, takes none); everything else is counted and dropped, and a
//! control payload is answered with the reason (`target::refusal_answer`).

use relnav_wire::{Message, TargetId};

use crate::outlet::{Inbound, Outgoing};
use crate::refusal::Refusal;
use crate::target::{control_message, refusal_answer};

/// The decision about one payload for a target that is not served.
#[derive(Debug, PartialEq)]
pub enum Admission {
    /// A valid configuration with a slot free: serve the target (its worker then handles
    /// this very payload, from its own queue).
    Serve,
    /// Refused; a control payload gets `answer` (a refusal status).
    Refuse {
        /// Why.
        refusal: Refusal,
        /// The status to put once (`Outlets::transient`), for a control payload.
        answer: Option<Outgoing>,
    },
}

/// Decide about `payload` on `channel` for `target`, which is not served; `slot_free`: a
/// new target may be served now.
pub fn admit(channel: Inbound, target: TargetId, payload: &[u8], slot_free: bool, max_targets: usize) -> Admission {
    if channel == Inbound::Pose {
        // decoding it would only tell which malformation it has: no run either way
        return Admission::Refuse { refusal: Refusal::NotConfigured, answer: None };
    }
    let refusal = match control_message(target, payload) {
        Ok(Message::Configure(_)) if slot_free => return Admission::Serve,
        Ok(Message::Configure(_)) => Refusal::TooManyTargets { max_targets },
        Ok(_) => Refusal::NotConfigured, // an end of run for a run that is not in progress
        Err(r) => r,
    };
    let answer = Some(refusal_answer(target, payload, &refusal));
    Admission::Refuse { refusal, answer }
}
