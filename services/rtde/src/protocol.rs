//! RTDE packages: a 3-byte header (`u16` size of the whole package, big-endian, then a
//! `u8` type) and a payload whose layout the type decides. Protocol version 2 only (the
//! text message and the output set-up differ in version 1; every controller since CB3
//! 3.3 speaks 2).

use std::fmt;

/// The package types (the ASCII letter of each).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PackageType {
    RequestProtocolVersion,
    GetUrControlVersion,
    TextMessage,
    DataPackage,
    SetupOutputs,
    SetupInputs,
    Start,
    Pause,
}

impl PackageType {
    pub fn code(self) -> u8 {
        match self {
            PackageType::RequestProtocolVersion => b'V',
            PackageType::GetUrControlVersion => b'v',
            PackageType::TextMessage => b'M',
            PackageType::DataPackage => b'U',
            PackageType::SetupOutputs => b'O',
            PackageType::SetupInputs => b'I',
            PackageType::Start => b'S',
            PackageType::Pause => b'P',
        }
    }

    pub fn from_code(code: u8) -> Option<Self> {
        Some(match code {
            b'V' => PackageType::RequestProtocolVersion,
            b'v' => PackageType::GetUrControlVersion,
            b'M' => PackageType::TextMessage,
            b'U' => PackageType::DataPackage,
            b'O' => PackageType::SetupOutputs,
            b'I' => PackageType::SetupInputs,
            b'S' => PackageType::Start,
            b'P' => PackageType::Pause,
            _ => return None,
        })
    }
}

/// Why bytes are not an RTDE package.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum RtdeError {
    #[error("package size {0} is below the 3-byte header")]
    Size(usize),
    #[error("unknown package type {0:#04x}")]
    Type(u8),
    #[error("{what}: payload of {got} bytes, expected {expected}")]
    Payload { what: &'static str, got: usize, expected: String },
    #[error("{0}: not UTF-8 text")]
    Text(&'static str),
    #[error("package of {0} bytes exceeds RTDE's 65535")]
    TooLong(usize),
    #[error("{0}")]
    Recipe(String),
}

/// The text message's severity (RTDE's "warning level").
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Level {
    Exception,
    Error,
    Warning,
    Info,
}

impl Level {
    fn code(self) -> u8 {
        match self {
            Level::Exception => 0,
            Level::Error => 1,
            Level::Warning => 2,
            Level::Info => 3,
        }
    }
    fn from_code(c: u8) -> Self {
        match c {
            0 => Level::Exception,
            1 => Level::Error,
            2 => Level::Warning,
            _ => Level::Info,
        }
    }
}

impl fmt::Display for Level {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Level::Exception => "exception",
            Level::Error => "error",
            Level::Warning => "warning",
            Level::Info => "info",
        })
    }
}

/// One package, either direction. Requests and replies share a type code; which one a
/// payload is depends on who sent it, so decoding is told (`from_controller`).
#[derive(Debug, Clone, PartialEq)]
pub enum Package {
    /// Client → controller: the protocol version it wants.
    ProtocolVersionRequest(u16),
    /// Controller → client: accepted or not.
    ProtocolVersionReply(bool),
    UrControlVersionRequest,
    UrControlVersion {
        major: u32,
        minor: u32,
        bugfix: u32,
        build: u32,
    },
    TextMessage {
        message: String,
        source: String,
        level: Level,
    },
    /// Client → controller: output recipe at `frequency` Hz.
    SetupOutputs {
        frequency: f64,
        names: Vec<String>,
    },
    /// Controller → client: the recipe's id and the variables' types (`NOT_FOUND` for an
    /// unknown name; id 0: refused).
    SetupOutputsReply {
        recipe_id: u8,
        types: Vec<String>,
    },
    SetupInputs {
        names: Vec<String>,
    },
    /// `IN_USE` for a variable another client writes, `NOT_FOUND` for an unknown name.
    SetupInputsReply {
        recipe_id: u8,
        types: Vec<String>,
    },
    StartRequest,
    StartReply(bool),
    PauseRequest,
    PauseReply(bool),
    /// A recipe's values (see [`crate::Recipe`]), either direction.
    Data {
        recipe_id: u8,
        payload: Vec<u8>,
    },
}

impl Package {
    pub fn package_type(&self) -> PackageType {
        match self {
            Package::ProtocolVersionRequest(_) | Package::ProtocolVersionReply(_) => PackageType::RequestProtocolVersion,
            Package::UrControlVersionRequest | Package::UrControlVersion { .. } => PackageType::GetUrControlVersion,
            Package::TextMessage { .. } => PackageType::TextMessage,
            Package::SetupOutputs { .. } | Package::SetupOutputsReply { .. } => PackageType::SetupOutputs,
            Package::SetupInputs { .. } | Package::SetupInputsReply { .. } => PackageType::SetupInputs,
            Package::StartRequest | Package::StartReply(_) => PackageType::Start,
            Package::PauseRequest | Package::PauseReply(_) => PackageType::Pause,
            Package::Data { .. } => PackageType::DataPackage,
        }
    }

    /// The whole package, header included.
    pub fn encode(&self) -> Result<Vec<u8>, RtdeError> {
        let mut p = Vec::new();
        match self {
            Package::ProtocolVersionRequest(v) => p.extend_from_slice(&v.to_be_bytes()),
            Package::ProtocolVersionReply(ok) | Package::StartReply(ok) | Package::PauseReply(ok) => p.push(u8::from(*ok)),
            Package::UrControlVersionRequest | Package::StartRequest | Package::PauseRequest => {}
            Package::UrControlVersion { major, minor, bugfix, build } => {
                for v in [major, minor, bugfix, build] {
                    p.extend_from_slice(&v.to_be_bytes());
                }
            }
            Package::TextMessage { message, source, level } => {
                for s in [message, source] {
                    let b = s.as_bytes();
                    let n = b.len().min(255);
                    p.push(n as u8);
                    p.extend_from_slice(&b[..n]);
                }
                p.push(level.code());
            }
            Package::SetupOutputs { frequency, names } => {
                p.extend_from_slice(&frequency.to_be_bytes());
                p.extend_from_slice(names.join(",").as_bytes());
            }
            Package::SetupInputs { names } => p.extend_from_slice(names.join(",").as_bytes()),
            Package::SetupOutputsReply { recipe_id, types } | Package::SetupInputsReply { recipe_id, types } => {
                p.push(*recipe_id);
                p.extend_from_slice(types.join(",").as_bytes());
            }
            Package::Data { recipe_id, payload } => {
                p.push(*recipe_id);
                p.extend_from_slice(payload);
            }
        }
        let size = p.len() + 3;
        let Ok(size16) = u16::try_from(size) else { return Err(RtdeError::TooLong(size)) };
        let mut out = Vec::with_capacity(size);
        out.extend_from_slice(&size16.to_be_bytes());
        out.push(self.package_type().code());
        out.extend_from_slice(&p);
        Ok(out)
    }

    /// The next package in `buf`: `Ok(None)` when `buf` does not hold a whole one yet,
    /// else the package and how many bytes it took.
    pub fn decode(buf: &[u8], from_controller: bool) -> Result<Option<(Package, usize)>, RtdeError> {
        if buf.len() < 3 {
            return Ok(None);
        }
        let size = u16::from_be_bytes([buf[0], buf[1]]) as usize;
        if size < 3 {
            return Err(RtdeError::Size(size));
        }
        if buf.len() < size {
            return Ok(None);
        }
        let ty = PackageType::from_code(buf[2]).ok_or(RtdeError::Type(buf[2]))?;
        let p = &buf[3..size];
        Ok(Some((decode_payload(ty, p, from_controller)?, size)))
    }
}

fn exact<'a>(what: &'static str, p: &'a [u8], n: usize) -> Result<&'a [u8], RtdeError> {
    if p.len() == n {
        Ok(p)
    } else {
        Err(RtdeError::Payload { what, got: p.len(), expected: n.to_string() })
    }
}

fn text(what: &'static str, p: &[u8]) -> Result<String, RtdeError> {
    std::str::from_utf8(p).map(str::to_string).map_err(|_| RtdeError::Text(what))
}

/// A comma-separated list; empty entries are dropped (ur_rtde ends its recipe with a comma).
fn list(what: &'static str, p: &[u8]) -> Result<Vec<String>, RtdeError> {
    Ok(text(what, p)?.split(',').map(str::trim).filter(|v| !v.is_empty()).map(str::to_string).collect())
}

fn flag(what: &'static str, p: &[u8]) -> Result<bool, RtdeError> {
    Ok(exact(what, p, 1)?[0] != 0)
}

fn decode_payload(ty: PackageType, p: &[u8], from_controller: bool) -> Result<Package, RtdeError> {
    let short = |what: &'static str, expected: &str| RtdeError::Payload { what, got: p.len(), expected: expected.to_string() };
    Ok(match (ty, from_controller) {
        (PackageType::RequestProtocolVersion, false) => {
            let b = exact("protocol version request", p, 2)?;
            Package::ProtocolVersionRequest(u16::from_be_bytes([b[0], b[1]]))
        }
        (PackageType::RequestProtocolVersion, true) => Package::ProtocolVersionReply(flag("protocol version reply", p)?),
        (PackageType::GetUrControlVersion, false) => {
            exact("controller version request", p, 0)?;
            Package::UrControlVersionRequest
        }
        (PackageType::GetUrControlVersion, true) => {
            let b = exact("controller version", p, 16)?;
            let w = |k: usize| u32::from_be_bytes([b[4 * k], b[4 * k + 1], b[4 * k + 2], b[4 * k + 3]]);
            Package::UrControlVersion { major: w(0), minor: w(1), bugfix: w(2), build: w(3) }
        }
        (PackageType::TextMessage, _) => {
            let mut at = 0;
            let mut field = |what: &'static str| -> Result<String, RtdeError> {
                let n = *p.get(at).ok_or_else(|| short(what, "a length byte"))? as usize;
                let s = p.get(at + 1..at + 1 + n).ok_or_else(|| short(what, &format!("{n} bytes of text")))?;
                at += 1 + n;
                text(what, s)
            };
            let message = field("text message")?;
            let source = field("text message source")?;
            let level = Level::from_code(*p.get(at).ok_or_else(|| short("text message level", "a level byte"))?);
            Package::TextMessage { message, source, level }
        }
        (PackageType::SetupOutputs, false) => {
            if p.len() < 8 {
                return Err(short("output set-up", "8 bytes of frequency and the names"));
            }
            let frequency = f64::from_be_bytes(p[..8].try_into().expect("8 bytes"));
            Package::SetupOutputs { frequency, names: list("output set-up", &p[8..])? }
        }
        (PackageType::SetupOutputs, true) => {
            let (id, rest) = p.split_first().ok_or_else(|| short("output set-up reply", "a recipe id"))?;
            Package::SetupOutputsReply { recipe_id: *id, types: list("output set-up reply", rest)? }
        }
        (PackageType::SetupInputs, false) => Package::SetupInputs { names: list("input set-up", p)? },
        (PackageType::SetupInputs, true) => {
            let (id, rest) = p.split_first().ok_or_else(|| short("input set-up reply", "a recipe id"))?;
            Package::SetupInputsReply { recipe_id: *id, types: list("input set-up reply", rest)? }
        }
        (PackageType::Start, false) => {
            exact("start request", p, 0)?;
            Package::StartRequest
        }
        (PackageType::Start, true) => Package::StartReply(flag("start reply", p)?),
        (PackageType::Pause, false) => {
            exact("pause request", p, 0)?;
            Package::PauseRequest
        }
        (PackageType::Pause, true) => Package::PauseReply(flag("pause reply", p)?),
        (PackageType::DataPackage, _) => {
            let (id, rest) = p.split_first().ok_or_else(|| short("data package", "a recipe id"))?;
            Package::Data { recipe_id: *id, payload: rest.to_vec() }
        }
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn round_trip(p: Package, from_controller: bool) {
        let bytes = p.encode().unwrap();
        assert_eq!(u16::from_be_bytes([bytes[0], bytes[1]]) as usize, bytes.len());
        assert_eq!(Package::decode(&bytes, from_controller).unwrap(), Some((p, bytes.len())));
        assert_eq!(Package::decode(&bytes[..bytes.len() - 1], from_controller).unwrap(), None, "a partial package waits");
    }

    #[test]
    fn every_package_round_trips() {
        round_trip(Package::ProtocolVersionRequest(2), false);
        round_trip(Package::ProtocolVersionReply(true), true);
        round_trip(Package::UrControlVersionRequest, false);
        round_trip(Package::UrControlVersion { major: 5, minor: 11, bugfix: 4, build: 1234 }, true);
        round_trip(Package::TextMessage { message: "hello".into(), source: "wrenchflow".into(), level: Level::Warning }, true);
        round_trip(Package::SetupOutputs { frequency: 500.0, names: vec!["timestamp".into(), "actual_q".into()] }, false);
        round_trip(Package::SetupOutputsReply { recipe_id: 1, types: vec!["DOUBLE".into(), "VECTOR6D".into()] }, true);
        round_trip(Package::SetupInputs { names: vec!["input_bit_register_64".into()] }, false);
        round_trip(Package::SetupInputsReply { recipe_id: 2, types: vec!["BOOL".into()] }, true);
        round_trip(Package::StartRequest, false);
        round_trip(Package::StartReply(true), true);
        round_trip(Package::PauseRequest, false);
        round_trip(Package::PauseReply(false), true);
        round_trip(Package::Data { recipe_id: 1, payload: vec![1, 2, 3] }, true);
    }

    /// Bytes as UR's guide lays them out, written by hand.
    #[test]
    fn the_wire_layout_is_the_guides() {
        assert_eq!(Package::ProtocolVersionRequest(2).encode().unwrap(), [0, 5, b'V', 0, 2]);
        assert_eq!(Package::StartRequest.encode().unwrap(), [0, 3, b'S']);
        let mut o = vec![0, 3 + 8 + 8, b'O'];
        o.extend_from_slice(&125.0f64.to_be_bytes());
        o.extend_from_slice(b"actual_q");
        assert_eq!(Package::SetupOutputs { frequency: 125.0, names: vec!["actual_q".into()] }.encode().unwrap(), o);
    }

    #[test]
    fn a_trailing_comma_is_no_variable() {
        let mut b = vec![0, 0, b'O'];
        b.extend_from_slice(&500.0f64.to_be_bytes());
        b.extend_from_slice(b"timestamp,actual_q,");
        b[1] = b.len() as u8;
        let (p, _) = Package::decode(&b, false).unwrap().unwrap();
        assert_eq!(p, Package::SetupOutputs { frequency: 500.0, names: vec!["timestamp".into(), "actual_q".into()] });
    }

    #[test]
    fn bad_bytes_are_named_errors() {
        assert_eq!(Package::decode(&[0, 2, b'V'], true), Err(RtdeError::Size(2)));
        assert_eq!(Package::decode(&[0, 3, b'x'], true), Err(RtdeError::Type(b'x')));
        assert!(matches!(Package::decode(&[0, 4, b'v', 1], true), Err(RtdeError::Payload { what: "controller version", .. })));
        assert!(matches!(Package::decode(&[0, 5, b'M', 9, b'a'], true), Err(RtdeError::Payload { what: "text message", .. })));
        assert!(matches!(Package::decode(&[0, 5, b'O', 0xff, 0xfe], false), Err(RtdeError::Payload { .. })));
        assert!(Package::Data { recipe_id: 1, payload: vec![0; 70_000] }.encode().is_err());
    }
}
