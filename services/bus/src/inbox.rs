//! The admission every stage applies to the samples of its input stream, so no stage
//! shell repeats it: decode, require a header, drop a duplicate or older seq (a stage must
//! never step its algorithm backwards), count a gap but keep the sample (upstream lost
//! data; the newest sample is still the best one), note the header's trace for the
//! latency statistics. Each rejection is counted by cause in the stage's status with a
//! message naming the key and seq.

use prost::Message;
use wrenchflow_core::msg::{Headed, MessageName};
use wrenchflow_core::seq::{SeqCheck, SeqTracker};
use wrenchflow_core::stage::Reject;

use crate::{decode, StatusHandle};

/// An admitted sample with its header's seq and source time.
pub struct Admitted<M> {
    pub msg: M,
    pub seq: u64,
    pub source_time: f64,
}

pub struct Inbox {
    seq: SeqTracker,
    status: StatusHandle,
}

impl Inbox {
    pub fn new(status: StatusHandle) -> Self {
        Inbox { seq: SeqTracker::default(), status }
    }

    /// The sample on `key`, or why it must be dropped (already counted).
    pub fn admit<M: Message + Default + Headed + MessageName>(
        &mut self,
        key: &str,
        payload: &[u8],
        received_ns: u64,
    ) -> Result<Admitted<M>, Reject> {
        self.status.sample_in();
        let refuse = |status: &StatusHandle, r: Reject| {
            status.reject(r.cause, r.message.clone());
            Err(r)
        };
        let msg = match decode::<M>(key, payload) {
            Ok(m) => m,
            Err(e) => return refuse(&self.status, Reject::new("malformed", e)),
        };
        let Some(header) = msg.header() else {
            let name = M::NAME.rsplit('.').next().unwrap_or(M::NAME);
            return refuse(&self.status, Reject::new("malformed", format!("{key}: {name} without header")));
        };
        let restarts = self.seq.restarts();
        let check = self.seq.check_in_run(header.seq, header.epoch);
        if self.seq.restarts() > restarts {
            tracing::info!(key, seq = header.seq, epoch = header.epoch, "the source started a new run: its sequence starts over");
        }
        match check {
            SeqCheck::Next => {}
            SeqCheck::Gap(k) => self.status.reject("gap", format!("{key}: {k} samples missing before seq {}", header.seq)),
            SeqCheck::Stale => {
                let last = self.seq.last().unwrap_or(0);
                return refuse(&self.status, Reject::new("out_of_order", format!("{key}: seq {} is not after {last}", header.seq)));
            }
        }
        self.status.observe_trace(header, received_ns);
        let (seq, source_time) = (header.seq, header.source_time);
        Ok(Admitted { msg, seq, source_time })
    }

    /// [`Self::admit`] for a Zenoh sample.
    pub fn admit_sample<M: Message + Default + Headed + MessageName>(
        &mut self,
        s: &crate::Received,
        received_ns: u64,
    ) -> Result<Admitted<M>, Reject> {
        self.admit(s.key_expr().as_str(), &s.payload().to_bytes(), received_ns)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use wrenchflow_core::msg::{Header, JointState};

    fn encoded(seq: Option<u64>) -> Vec<u8> {
        let js = JointState { header: seq.map(|s| Header::source("r", s, 0, 0.0)), ..Default::default() };
        js.encode_to_vec()
    }

    #[test]
    fn drops_malformed_headerless_and_stale_counts_gaps() {
        let status = StatusHandle::new("r", "dynamics", "main");
        let mut inbox = Inbox::new(status.clone());
        assert!(inbox.admit::<JointState>("k", &encoded(Some(1)), 0).is_ok());
        assert!(inbox.admit::<JointState>("k", &[0xff, 0xff, 0xff], 0).is_err());
        assert!(inbox.admit::<JointState>("k", &encoded(None), 0).is_err());
        assert!(inbox.admit::<JointState>("k", &encoded(Some(1)), 0).is_err(), "duplicate");
        assert!(inbox.admit::<JointState>("k", &encoded(Some(4)), 0).is_ok(), "a gap keeps the sample");
        let r = status.rejects();
        assert_eq!((r["malformed"], r["out_of_order"], r["gap"]), (2, 1, 1));
        assert_eq!(status.counts().0, 5, "every sample counted in");
    }
}
