//! Messages generated from `proto/wrenchflow.proto` (the source of truth for the wire).

#[allow(clippy::all)]
mod generated {
    include!(concat!(env!("OUT_DIR"), "/wrenchflow.v1.rs"));
}
pub use generated::*;

/// The encoded `FileDescriptorSet` of the schema, embedded in MCAP recordings so any
/// protobuf reader can decode the channels without this crate.
pub const FILE_DESCRIPTOR_SET: &[u8] = include_bytes!(concat!(env!("OUT_DIR"), "/wrenchflow_descriptor.bin"));

/// Fully-qualified protobuf name of a message, as MCAP schemas and Foxglove expect it.
pub trait MessageName {
    const NAME: &'static str;
}
macro_rules! names {
    ($($t:ident),*) => { $(impl MessageName for $t { const NAME: &'static str = concat!("wrenchflow.v1.", stringify!($t)); })* };
}
names!(JointState, Truth, ModelSample, ExternalTorque, Wrench, SafetyState, StopCommand, StopAck, JointCommand, Status);
names!(ActiveEstimator, SourceEnd, SafetyEvent);

/// A sample of a data stream: it carries the source's [`Header`] (seq, time, trace).
pub trait Headed {
    fn header(&self) -> Option<&Header>;
    fn header_mut(&mut self) -> Option<&mut Header>;
}
macro_rules! headed {
    ($($t:ident),*) => { $(impl Headed for $t {
        fn header(&self) -> Option<&Header> { self.header.as_ref() }
        fn header_mut(&mut self) -> Option<&mut Header> { self.header.as_mut() }
    })* };
}
headed!(JointState, Truth, ModelSample, ExternalTorque, Wrench, SafetyState, JointCommand);

impl Header {
    /// A fresh header for a sample produced at the source.
    pub fn source(robot: &str, seq: u64, stamp_ns: u64, source_time: f64) -> Self {
        Header { robot: robot.to_string(), seq, stamp_ns, source_time, trace: Vec::new(), epoch: 0 }
    }

    /// The source's run (`epoch`): a looping replay's wrap starts the next one.
    pub fn with_epoch(mut self, epoch: u32) -> Self {
        self.epoch = epoch;
        self
    }

    /// Appends this stage's hop to the trace.
    pub fn push_stamp(&mut self, stage: &str, instance: &str, received_ns: u64, sent_ns: u64) {
        self.trace.push(Stamp { stage: stage.to_string(), instance: instance.to_string(), received_ns, sent_ns });
    }
}

/// Checks that every value of a field is finite; the error names the field.
pub fn check_finite(field: &str, values: &[f64]) -> Result<(), String> {
    match values.iter().position(|v| !v.is_finite()) {
        None => Ok(()),
        Some(i) => Err(format!("{field}[{i}] is not finite ({})", values[i])),
    }
}

/// Checks the length of a per-joint field.
pub fn check_len(field: &str, values: &[f64], n: usize) -> Result<(), String> {
    if values.len() == n {
        Ok(())
    } else {
        Err(format!("{field} has {} values, expected {n}", values.len()))
    }
}
