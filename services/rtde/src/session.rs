//! The controller's side of one RTDE connection, as a state machine with no socket: bytes
//! from the client go in, the packages to send back come out, and data packages are made
//! on request from whatever provides the values. The `ur-replay` test server puts it on a
//! TCP socket; its tests drive it directly.

use crate::catalog::{self, VarType};
use crate::protocol::{Level, Package, RtdeError};
use crate::recipe::{Recipe, Value};

/// What the controller says it is (the client chooses its frequency by the major version:
/// CB3 3.x streams at ≤ 125 Hz, e-Series 5.x at ≤ 500 Hz).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ControllerVersion {
    pub major: u32,
    pub minor: u32,
    pub bugfix: u32,
    pub build: u32,
}

impl ControllerVersion {
    /// The highest output frequency a controller of this version allows, Hz.
    pub fn max_frequency(&self) -> f64 {
        if self.major >= 5 {
            500.0
        } else {
            125.0
        }
    }
}

/// Something a client did that the server records (the tests check it).
#[derive(Debug, Clone, PartialEq)]
pub enum ClientEvent {
    ProtocolVersion(u16),
    Outputs {
        frequency: f64,
        names: Vec<String>,
    },
    Inputs {
        names: Vec<String>,
    },
    Start,
    Pause,
    /// An input data package: the recipe's variables and their values.
    Input {
        recipe_id: u8,
        values: Vec<(String, Value)>,
    },
    Text(String),
}

/// One client connection's state.
#[derive(Debug)]
pub struct ControllerSession {
    version: ControllerVersion,
    protocol: Option<u16>,
    output: Option<(Recipe, f64)>,
    inputs: Vec<Recipe>,
    running: bool,
    buf: Vec<u8>,
    events: Vec<ClientEvent>,
}

impl ControllerSession {
    pub fn new(version: ControllerVersion) -> Self {
        ControllerSession { version, protocol: None, output: None, inputs: Vec::new(), running: false, buf: Vec::new(), events: Vec::new() }
    }

    /// Whether the client has started the output stream.
    pub fn streaming(&self) -> bool {
        self.running && self.output.is_some()
    }

    /// The output recipe and the frequency the client asked for.
    pub fn output(&self) -> Option<&(Recipe, f64)> {
        self.output.as_ref()
    }

    /// What the clients did since the last call.
    pub fn take_events(&mut self) -> Vec<ClientEvent> {
        std::mem::take(&mut self.events)
    }

    /// Bytes from the client: the encoded replies, in order. An error is a package the
    /// session cannot parse; the connection is then closed (as a controller does).
    pub fn receive(&mut self, bytes: &[u8]) -> Result<Vec<u8>, RtdeError> {
        self.buf.extend_from_slice(bytes);
        let mut out = Vec::new();
        while let Some((p, used)) = Package::decode(&self.buf, false)? {
            self.buf.drain(..used);
            for reply in self.handle(p)? {
                out.extend_from_slice(&reply.encode()?);
            }
        }
        Ok(out)
    }

    fn handle(&mut self, p: Package) -> Result<Vec<Package>, RtdeError> {
        Ok(match p {
            Package::ProtocolVersionRequest(v) => {
                self.events.push(ClientEvent::ProtocolVersion(v));
                let ok = v == 2;
                if ok {
                    self.protocol = Some(v);
                }
                vec![Package::ProtocolVersionReply(ok)]
            }
            Package::UrControlVersionRequest => {
                let ControllerVersion { major, minor, bugfix, build } = self.version;
                vec![Package::UrControlVersion { major, minor, bugfix, build }]
            }
            Package::SetupOutputs { frequency, names } => {
                self.events.push(ClientEvent::Outputs { frequency, names: names.clone() });
                let types: Vec<String> =
                    names.iter().map(|n| catalog::output(n).map_or("NOT_FOUND".to_string(), |t| t.name().to_string())).collect();
                let valid = frequency > 0.0 && frequency <= self.version.max_frequency() && !names.is_empty();
                let served = types.iter().all(|t| t != "NOT_FOUND");
                if self.running || !valid || !served {
                    let mut replies = Vec::new();
                    if !valid {
                        replies.push(text(format!(
                            "output frequency {frequency} Hz: this controller streams at up to {} Hz",
                            self.version.max_frequency()
                        )));
                    }
                    replies.push(Package::SetupOutputsReply { recipe_id: 0, types });
                    replies
                } else {
                    self.output = Some((Recipe::from_reply(1, &names, &types)?, frequency));
                    vec![Package::SetupOutputsReply { recipe_id: 1, types }]
                }
            }
            Package::SetupInputs { names } => {
                self.events.push(ClientEvent::Inputs { names: names.clone() });
                let in_use = |n: &String| self.inputs.iter().any(|r| r.names.contains(n));
                let types: Vec<String> = names
                    .iter()
                    .map(|n| match catalog::input(n) {
                        None => "NOT_FOUND".to_string(),
                        Some(_) if in_use(n) => "IN_USE".to_string(),
                        Some(t) => t.name().to_string(),
                    })
                    .collect();
                // Input recipe ids follow the output's (1); at most 255.
                let id = self.inputs.len() + 2;
                match (u8::try_from(id), Recipe::from_reply(id.min(255) as u8, &names, &types)) {
                    (Ok(_), Ok(r)) if !self.running => {
                        self.inputs.push(r);
                        vec![Package::SetupInputsReply { recipe_id: id as u8, types }]
                    }
                    _ => vec![Package::SetupInputsReply { recipe_id: 0, types }],
                }
            }
            Package::StartRequest => {
                self.events.push(ClientEvent::Start);
                self.running = self.output.is_some() || !self.inputs.is_empty();
                vec![Package::StartReply(self.running)]
            }
            Package::PauseRequest => {
                self.events.push(ClientEvent::Pause);
                self.running = false;
                vec![Package::PauseReply(true)]
            }
            Package::Data { recipe_id, payload } => {
                let Some(r) = self.inputs.iter().find(|r| r.id == recipe_id) else {
                    return Ok(vec![text(format!("data package for unknown input recipe {recipe_id}"))]);
                };
                match r.decode(&payload) {
                    Ok(values) => {
                        let values = r.names.iter().cloned().zip(values).collect();
                        self.events.push(ClientEvent::Input { recipe_id, values });
                        Vec::new()
                    }
                    Err(e) => vec![text(format!("input recipe {recipe_id}: {e}"))],
                }
            }
            Package::TextMessage { message, .. } => {
                self.events.push(ClientEvent::Text(message));
                Vec::new()
            }
            // Replies a client has no business sending.
            other => vec![text(format!("unexpected package from a client: {:?}", other.package_type()))],
        })
    }

    /// The data package of one output sample: `value(name, type)` gives each variable of
    /// the recipe (None: its zero, as for a variable the source does not record). None
    /// when the client has not started a stream.
    pub fn data_package(&self, mut value: impl FnMut(&str, VarType) -> Option<Value>) -> Result<Option<Vec<u8>>, RtdeError> {
        let Some((recipe, _)) = self.output.as_ref().filter(|_| self.running) else { return Ok(None) };
        let values: Vec<Value> = recipe
            .names
            .iter()
            .zip(&recipe.types)
            .map(|(n, t)| value(n, *t).filter(|v| v.var_type() == *t).unwrap_or_else(|| Value::zero(*t)))
            .collect();
        let payload = recipe.encode(&values)?;
        Ok(Some(Package::Data { recipe_id: recipe.id, payload }.encode()?))
    }
}

fn text(message: String) -> Package {
    Package::TextMessage { message, source: "wrenchflow ur-replay".into(), level: Level::Warning }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn replies(bytes: &[u8]) -> Vec<Package> {
        let mut out = Vec::new();
        let mut at = 0;
        while let Some((p, n)) = Package::decode(&bytes[at..], true).unwrap() {
            out.push(p);
            at += n;
        }
        out
    }

    fn send(s: &mut ControllerSession, p: Package) -> Vec<Package> {
        replies(&s.receive(&p.encode().unwrap()).unwrap())
    }

    const E_SERIES: ControllerVersion = ControllerVersion { major: 5, minor: 11, bugfix: 0, build: 0 };

    #[test]
    fn a_client_negotiates_sets_up_starts_and_reads_its_recipe() {
        let mut s = ControllerSession::new(E_SERIES);
        assert_eq!(send(&mut s, Package::ProtocolVersionRequest(2)), [Package::ProtocolVersionReply(true)]);
        assert_eq!(
            send(&mut s, Package::UrControlVersionRequest),
            [Package::UrControlVersion { major: 5, minor: 11, bugfix: 0, build: 0 }]
        );
        let names: Vec<String> = ["timestamp", "actual_q", "runtime_state"].map(String::from).to_vec();
        assert_eq!(
            send(&mut s, Package::SetupOutputs { frequency: 500.0, names: names.clone() }),
            [Package::SetupOutputsReply { recipe_id: 1, types: ["DOUBLE", "VECTOR6D", "UINT32"].map(String::from).to_vec() }]
        );
        assert_eq!(s.data_package(|_, _| None).unwrap(), None, "nothing before start");
        assert_eq!(send(&mut s, Package::StartRequest), [Package::StartReply(true)]);
        let pkg = s
            .data_package(|n, _| match n {
                "timestamp" => Some(Value::Double(1.5)),
                "actual_q" => Some(Value::Vector6d([1.0, 2.0, 3.0, 4.0, 5.0, 6.0])),
                _ => None,
            })
            .unwrap()
            .unwrap();
        let Package::Data { recipe_id, payload } = replies(&pkg).remove(0) else { panic!("a data package") };
        let r = &s.output().unwrap().0;
        assert_eq!(recipe_id, 1);
        assert_eq!(r.decode(&payload).unwrap(), [Value::Double(1.5), Value::Vector6d([1.0, 2.0, 3.0, 4.0, 5.0, 6.0]), Value::Uint32(0)]);
        assert_eq!(send(&mut s, Package::PauseRequest), [Package::PauseReply(true)]);
        assert!(!s.streaming());
    }

    #[test]
    fn inputs_are_recorded_and_refusals_are_answered() {
        let mut s = ControllerSession::new(ControllerVersion { major: 3, minor: 15, bugfix: 0, build: 0 });
        assert_eq!(send(&mut s, Package::ProtocolVersionRequest(1)), [Package::ProtocolVersionReply(false)]);
        let r = send(&mut s, Package::SetupOutputs { frequency: 500.0, names: vec!["actual_q".into()] });
        assert!(matches!(&r[0], Package::TextMessage { message, .. } if message.contains("up to 125 Hz")), "{r:?}");
        assert!(matches!(r[1], Package::SetupOutputsReply { recipe_id: 0, .. }));
        let r = send(&mut s, Package::SetupOutputs { frequency: 125.0, names: vec!["actual_qdd".into()] });
        assert_eq!(r, [Package::SetupOutputsReply { recipe_id: 0, types: vec!["NOT_FOUND".into()] }]);
        let names = vec!["input_bit_register_64".to_string(), "input_double_register_24".to_string()];
        let r = send(&mut s, Package::SetupInputs { names: names.clone() });
        assert_eq!(r, [Package::SetupInputsReply { recipe_id: 2, types: vec!["BOOL".into(), "DOUBLE".into()] }]);
        let r = send(&mut s, Package::SetupInputs { names: vec!["input_bit_register_64".into()] });
        assert_eq!(r, [Package::SetupInputsReply { recipe_id: 0, types: vec!["IN_USE".into()] }], "written by the other recipe");
        assert_eq!(send(&mut s, Package::StartRequest), [Package::StartReply(true)]);
        let recipe = Recipe::from_reply(2, &names, &["BOOL".to_string(), "DOUBLE".to_string()]).unwrap();
        let payload = recipe.encode(&[Value::Bool(true), Value::Double(0.25)]).unwrap();
        assert!(send(&mut s, Package::Data { recipe_id: 2, payload }).is_empty());
        let events = s.take_events();
        assert!(events.contains(&ClientEvent::Input {
            recipe_id: 2,
            values: vec![("input_bit_register_64".into(), Value::Bool(true)), ("input_double_register_24".into(), Value::Double(0.25))]
        }));
        let r = send(&mut s, Package::Data { recipe_id: 9, payload: vec![] });
        assert!(matches!(&r[0], Package::TextMessage { message, .. } if message.contains("unknown input recipe 9")));
    }

    #[test]
    fn bytes_may_arrive_split_and_a_broken_package_is_an_error() {
        let mut s = ControllerSession::new(E_SERIES);
        let b = Package::ProtocolVersionRequest(2).encode().unwrap();
        assert!(s.receive(&b[..2]).unwrap().is_empty());
        assert_eq!(replies(&s.receive(&b[2..]).unwrap()), [Package::ProtocolVersionReply(true)]);
        assert!(s.receive(&[0, 3, b'x']).is_err());
    }
}
