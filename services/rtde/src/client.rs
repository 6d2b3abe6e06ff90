//! A blocking RTDE client: the handshake (protocol version 2, controller version, the
//! output recipe, optional input recipes, start), then one data package at a time. The
//! drive bridge's sources are synchronous (`DriveSource::next_sample` blocks until the
//! next sample), so this is plain `std::net` with read timeouts — a package older than
//! the timeout is the caller's fault to handle (it holds).

use std::io::{Read, Write};
use std::net::{TcpStream, ToSocketAddrs};
use std::time::Duration;

use crate::protocol::{Level, Package, RtdeError};
use crate::recipe::{Recipe, Value};
use crate::session::ControllerVersion;

/// Why the client stopped.
#[derive(Debug, thiserror::Error)]
pub enum ClientError {
    #[error("RTDE {addr}: {source}")]
    Io { addr: String, source: std::io::Error },
    #[error("RTDE {addr}: {source}")]
    Protocol { addr: String, source: RtdeError },
    #[error("RTDE {addr}: {what}")]
    Refused { addr: String, what: String },
    #[error("RTDE {addr}: the controller closed the connection")]
    Closed { addr: String },
}

impl ClientError {
    /// What went wrong, without the address (for a message that names it already).
    pub fn detail(&self) -> String {
        match self {
            ClientError::Io { source, .. } => source.to_string(),
            ClientError::Protocol { source, .. } => source.to_string(),
            ClientError::Refused { what, .. } => what.clone(),
            ClientError::Closed { .. } => "the controller closed the connection".into(),
        }
    }

    fn refused(addr: &str, what: impl Into<String>) -> Self {
        ClientError::Refused { addr: addr.to_string(), what: what.into() }
    }
}

/// One connection to a controller, streaming its output recipe.
pub struct RtdeClient {
    addr: String,
    stream: TcpStream,
    buf: Vec<u8>,
    version: ControllerVersion,
    output: Recipe,
    inputs: Vec<Recipe>,
    /// Text messages the controller sent (warnings, errors), oldest first, not yet taken.
    messages: Vec<(Level, String)>,
}

impl RtdeClient {
    /// Connects and streams `outputs` at `frequency` Hz (None: the controller's maximum,
    /// 125 Hz on CB3, 500 Hz on e-Series), with one input recipe per entry of `inputs`.
    /// `timeout` bounds the connect and every read.
    pub fn connect(
        addr: &str,
        frequency: Option<f64>,
        outputs: &[&str],
        inputs: &[&[&str]],
        timeout: Duration,
    ) -> Result<RtdeClient, ClientError> {
        let mut c = RtdeClient::open(addr, timeout)?;
        // One package per write, at 500 Hz: no Nagle delay.
        c.stream.set_nodelay(true).map_err(|source| ClientError::Io { addr: addr.to_string(), source })?;
        c.version = c.negotiate()?;
        let frequency = frequency.unwrap_or_else(|| c.version.max_frequency());
        let names: Vec<String> = outputs.iter().map(|s| s.to_string()).collect();
        match c.request(Package::SetupOutputs { frequency, names: names.clone() })? {
            Package::SetupOutputsReply { recipe_id, types } => {
                c.output = Recipe::from_reply(recipe_id, &names, &types).map_err(|e| c.protocol(e))?;
            }
            other => return Err(c.unexpected("the output set-up", &other)),
        }
        for set in inputs {
            let names: Vec<String> = set.iter().map(|s| s.to_string()).collect();
            match c.request(Package::SetupInputs { names: names.clone() })? {
                Package::SetupInputsReply { recipe_id, types } => {
                    c.inputs.push(Recipe::from_reply(recipe_id, &names, &types).map_err(|e| c.protocol(e))?);
                }
                other => return Err(c.unexpected("an input set-up", &other)),
            }
        }
        match c.request(Package::StartRequest)? {
            Package::StartReply(true) => Ok(c),
            _ => Err(ClientError::refused(addr, "the controller refused to start the stream")),
        }
    }

    /// The controller's version, asked on a connection of its own that streams nothing.
    pub fn controller_version(addr: &str, timeout: Duration) -> Result<ControllerVersion, ClientError> {
        RtdeClient::open(addr, timeout)?.negotiate()
    }

    /// A connection before the handshake; `timeout` bounds the connect and every read.
    fn open(addr: &str, timeout: Duration) -> Result<RtdeClient, ClientError> {
        let io = |source| ClientError::Io { addr: addr.to_string(), source };
        let sock =
            addr.to_socket_addrs().map_err(io)?.next().ok_or_else(|| ClientError::refused(addr, "the address resolves to nothing"))?;
        let stream = TcpStream::connect_timeout(&sock, timeout).map_err(io)?;
        stream.set_read_timeout(Some(timeout)).map_err(io)?;
        stream.set_write_timeout(Some(timeout)).map_err(io)?;
        Ok(RtdeClient {
            addr: addr.to_string(),
            stream,
            buf: Vec::new(),
            version: ControllerVersion { major: 0, minor: 0, bugfix: 0, build: 0 },
            output: Recipe { id: 0, names: Vec::new(), types: Vec::new() },
            inputs: Vec::new(),
            messages: Vec::new(),
        })
    }

    /// Protocol version 2, then the controller's version.
    fn negotiate(&mut self) -> Result<ControllerVersion, ClientError> {
        match self.request(Package::ProtocolVersionRequest(2))? {
            Package::ProtocolVersionReply(true) => {}
            _ => return Err(ClientError::refused(&self.addr, "the controller does not speak RTDE protocol version 2")),
        }
        match self.request(Package::UrControlVersionRequest)? {
            Package::UrControlVersion { major, minor, bugfix, build } => Ok(ControllerVersion { major, minor, bugfix, build }),
            other => Err(self.unexpected("the version request", &other)),
        }
    }

    /// How long `next_values` waits for a package (the connect's `timeout` until set).
    pub fn set_read_timeout(&self, timeout: Duration) -> Result<(), ClientError> {
        self.stream.set_read_timeout(Some(timeout)).map_err(|source| ClientError::Io { addr: self.addr.clone(), source })
    }

    pub fn version(&self) -> ControllerVersion {
        self.version
    }

    pub fn output_recipe(&self) -> &Recipe {
        &self.output
    }

    pub fn input_recipes(&self) -> &[Recipe] {
        &self.inputs
    }

    /// Text messages the controller sent since the last call.
    pub fn take_messages(&mut self) -> Vec<(Level, String)> {
        std::mem::take(&mut self.messages)
    }

    /// The next output data package's values, in recipe order; blocks up to the timeout.
    pub fn next_values(&mut self) -> Result<Vec<Value>, ClientError> {
        loop {
            match self.next_package()? {
                Package::Data { recipe_id, payload } if recipe_id == self.output.id => {
                    return self.output.decode(&payload).map_err(|e| self.protocol(e));
                }
                Package::Data { recipe_id, .. } => {
                    return Err(ClientError::refused(&self.addr, format!("data package of unknown recipe {recipe_id}")))
                }
                // Replies to a pause or a late set-up, nothing to stream.
                _ => continue,
            }
        }
    }

    /// Writes one input recipe's values (`recipe` is an index into the `inputs` given to
    /// `connect`).
    pub fn send_inputs(&mut self, recipe: usize, values: &[Value]) -> Result<(), ClientError> {
        let r = self.inputs.get(recipe).ok_or_else(|| ClientError::refused(&self.addr, format!("no input recipe {recipe}")))?;
        let payload = r.encode(values).map_err(|e| ClientError::Protocol { addr: self.addr.clone(), source: e })?;
        let id = r.id;
        self.send(&Package::Data { recipe_id: id, payload })
    }

    /// A second handle on the connection that writes input recipe `recipe` from another
    /// thread (the stop path), while this one keeps reading.
    pub fn input_writer(&self, recipe: usize) -> Result<InputWriter, ClientError> {
        let r = self.inputs.get(recipe).ok_or_else(|| ClientError::refused(&self.addr, format!("no input recipe {recipe}")))?;
        let stream = self.stream.try_clone().map_err(|source| ClientError::Io { addr: self.addr.clone(), source })?;
        Ok(InputWriter { addr: self.addr.clone(), stream, recipe: r.clone() })
    }

    /// Asks the controller to pause the stream (the reply comes among the data).
    pub fn pause(&mut self) -> Result<(), ClientError> {
        self.send(&Package::PauseRequest)
    }

    fn protocol(&self, source: RtdeError) -> ClientError {
        ClientError::Protocol { addr: self.addr.clone(), source }
    }

    fn unexpected(&self, during: &str, p: &Package) -> ClientError {
        ClientError::refused(&self.addr, format!("{during}: the controller answered with a {:?} package", p.package_type()))
    }

    fn send(&mut self, p: &Package) -> Result<(), ClientError> {
        let bytes = p.encode().map_err(|e| self.protocol(e))?;
        self.stream.write_all(&bytes).map_err(|source| ClientError::Io { addr: self.addr.clone(), source })
    }

    /// Sends a request and returns the reply of the same type (text messages on the way
    /// are kept; data packages before a reply are dropped, as a late stream's).
    fn request(&mut self, p: Package) -> Result<Package, ClientError> {
        let ty = p.package_type();
        self.send(&p)?;
        loop {
            let r = self.next_package()?;
            if r.package_type() == ty {
                return Ok(r);
            }
        }
    }

    fn next_package(&mut self) -> Result<Package, ClientError> {
        loop {
            match Package::decode(&self.buf, true) {
                Ok(Some((p, used))) => {
                    self.buf.drain(..used);
                    if let Package::TextMessage { message, level, .. } = &p {
                        self.messages.push((*level, message.clone()));
                        continue;
                    }
                    return Ok(p);
                }
                Ok(None) => {}
                Err(e) => return Err(self.protocol(e)),
            }
            let mut chunk = [0u8; 4096];
            let n = match self.stream.read(&mut chunk) {
                Ok(n) => n,
                // A signal (a debugger, SIGSTOP/SIGCONT) is no fault of the connection.
                Err(e) if e.kind() == std::io::ErrorKind::Interrupted => continue,
                Err(source) => return Err(ClientError::Io { addr: self.addr.clone(), source }),
            };
            if n == 0 {
                return Err(ClientError::Closed { addr: self.addr.clone() });
            }
            self.buf.extend_from_slice(&chunk[..n]);
        }
    }
}

/// Writes one input recipe on a connection another thread reads (`RtdeClient::input_writer`).
pub struct InputWriter {
    addr: String,
    stream: TcpStream,
    recipe: Recipe,
}

impl InputWriter {
    pub fn recipe(&self) -> &Recipe {
        &self.recipe
    }

    /// One data package of the recipe's values, in its order, as one write.
    pub fn send(&mut self, values: &[Value]) -> Result<(), ClientError> {
        let payload = self.recipe.encode(values).map_err(|source| ClientError::Protocol { addr: self.addr.clone(), source })?;
        let bytes = Package::Data { recipe_id: self.recipe.id, payload }
            .encode()
            .map_err(|source| ClientError::Protocol { addr: self.addr.clone(), source })?;
        self.stream.write_all(&bytes).map_err(|source| ClientError::Io { addr: self.addr.clone(), source })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::session::{ClientEvent, ControllerSession};
    use std::net::TcpListener;

    /// A controller on a loopback socket: serves `n` samples of the client's recipe
    /// (`timestamp` = k / 500, `actual_q` = [k; 6]), then closes (n = 0: until the client
    /// goes); returns what it saw.
    fn controller(n: usize) -> (String, std::thread::JoinHandle<Vec<ClientEvent>>) {
        let l = TcpListener::bind("127.0.0.1:0").unwrap();
        let addr = l.local_addr().unwrap().to_string();
        let h = std::thread::spawn(move || {
            let (mut s, _) = l.accept().unwrap();
            s.set_read_timeout(Some(Duration::from_millis(20))).unwrap();
            let mut c = ControllerSession::new(ControllerVersion { major: 5, minor: 11, bugfix: 0, build: 0 });
            let mut events = Vec::new();
            let mut sent = 0;
            let mut buf = [0u8; 4096];
            while n == 0 || sent < n {
                match s.read(&mut buf) {
                    Ok(0) => break,
                    Ok(k) => {
                        let out = c.receive(&buf[..k]).unwrap();
                        s.write_all(&out).unwrap();
                    }
                    Err(_) => {}
                }
                if c.streaming() {
                    let k = sent as f64;
                    let pkg = c
                        .data_package(|name, _| match name {
                            "timestamp" => Some(Value::Double(k / 500.0)),
                            "actual_q" => Some(Value::Vector6d([k; 6])),
                            _ => None,
                        })
                        .unwrap()
                        .unwrap();
                    s.write_all(&pkg).unwrap();
                    sent += 1;
                }
                events.extend(c.take_events());
            }
            // Read what the client still sends before closing.
            std::thread::sleep(Duration::from_millis(50));
            if let Ok(k) = s.read(&mut buf) {
                let _ = c.receive(&buf[..k]);
            }
            events.extend(c.take_events());
            events
        });
        (addr, h)
    }

    #[test]
    fn streams_the_recipe_from_a_controller_and_writes_inputs() {
        let (addr, h) = controller(5);
        let mut c = RtdeClient::connect(
            &addr,
            None,
            &["timestamp", "actual_q", "runtime_state"],
            &[&["input_bit_register_64"]],
            Duration::from_secs(2),
        )
        .unwrap();
        assert_eq!(c.version().max_frequency(), 500.0);
        for k in 0..5 {
            let v = c.next_values().unwrap();
            assert_eq!(v[0], Value::Double(k as f64 / 500.0));
            assert_eq!(v[1].as_vector6(), Some([k as f64; 6]));
            assert_eq!(v[2], Value::Uint32(0));
        }
        c.send_inputs(0, &[Value::Bool(true)]).unwrap();
        assert!(matches!(c.next_values(), Err(ClientError::Closed { .. })), "the controller closed after 5");
        let events = h.join().unwrap();
        assert!(events.contains(&ClientEvent::Outputs {
            frequency: 500.0,
            names: vec!["timestamp".into(), "actual_q".into(), "runtime_state".into()]
        }));
        assert!(events.iter().any(|e| matches!(e, ClientEvent::Input { values, .. } if values[0].1 == Value::Bool(true))));
    }

    #[test]
    fn an_unknown_variable_is_refused_by_name() {
        let (addr, _h) = controller(0);
        let e = RtdeClient::connect(&addr, Some(125.0), &["actual_q", "actual_qdd"], &[], Duration::from_secs(2)).err().unwrap();
        assert!(e.to_string().contains("does not serve actual_qdd: NOT_FOUND"), "{e}");
    }
}
