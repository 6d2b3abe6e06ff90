//! A blocking client of the controller's dashboard server (port 29999): a greeting line,
//! then one reply line per command line (`stop`, `pause`, `play`, `safetymode`, …).

use std::io::{BufRead, BufReader, Write};
use std::net::{TcpStream, ToSocketAddrs};
use std::time::Duration;

use crate::client::ClientError;

pub struct Dashboard {
    addr: String,
    writer: TcpStream,
    reader: BufReader<TcpStream>,
    greeting: String,
    /// Replies to [`Dashboard::send`]s not read yet.
    pending: usize,
}

impl Dashboard {
    /// Connects and reads the greeting; `timeout` bounds the connect and every reply.
    pub fn connect(addr: &str, timeout: Duration) -> Result<Dashboard, ClientError> {
        let io = |source| ClientError::Io { addr: addr.to_string(), source };
        let sock = addr
            .to_socket_addrs()
            .map_err(io)?
            .next()
            .ok_or_else(|| ClientError::Refused { addr: addr.to_string(), what: "the address resolves to nothing".into() })?;
        let writer = TcpStream::connect_timeout(&sock, timeout).map_err(io)?;
        writer.set_read_timeout(Some(timeout)).map_err(io)?;
        writer.set_write_timeout(Some(timeout)).map_err(io)?;
        writer.set_nodelay(true).map_err(io)?;
        let reader = BufReader::new(writer.try_clone().map_err(io)?);
        let mut d = Dashboard { addr: addr.to_string(), writer, reader, greeting: String::new(), pending: 0 };
        d.greeting = d.read_line()?;
        Ok(d)
    }

    pub fn greeting(&self) -> &str {
        &self.greeting
    }

    /// Sends `cmd` and returns the controller's reply line (replies still owed to earlier
    /// [`Dashboard::send`]s are read first, so the answer is this command's).
    pub fn command(&mut self, cmd: &str) -> Result<String, ClientError> {
        while self.pending > 0 {
            self.reply()?;
        }
        self.send(cmd)?;
        self.reply()
    }

    /// Sends `cmd` without waiting for the reply (read it with [`Dashboard::reply`]): the
    /// stop path does not wait a round trip.
    pub fn send(&mut self, cmd: &str) -> Result<(), ClientError> {
        self.pending += 1;
        let mut line = String::with_capacity(cmd.len() + 1);
        line.push_str(cmd);
        line.push('\n');
        self.writer.write_all(line.as_bytes()).map_err(|source| ClientError::Io { addr: self.addr.clone(), source })
    }

    /// The oldest reply not read yet.
    pub fn reply(&mut self) -> Result<String, ClientError> {
        let r = self.read_line()?;
        self.pending = self.pending.saturating_sub(1);
        Ok(r)
    }

    fn read_line(&mut self) -> Result<String, ClientError> {
        let mut line = String::new();
        let n = self.reader.read_line(&mut line).map_err(|source| ClientError::Io { addr: self.addr.clone(), source })?;
        if n == 0 {
            return Err(ClientError::Closed { addr: self.addr.clone() });
        }
        Ok(line.trim_end().to_string())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::net::TcpListener;

    #[test]
    fn greets_then_answers_line_by_line() {
        let l = TcpListener::bind("127.0.0.1:0").unwrap();
        let addr = l.local_addr().unwrap().to_string();
        let h = std::thread::spawn(move || {
            let (s, _) = l.accept().unwrap();
            let mut w = s.try_clone().unwrap();
            w.write_all(b"Connected: Universal Robots Dashboard Server\n").unwrap();
            let mut seen = Vec::new();
            for line in BufReader::new(s).lines() {
                let line = line.unwrap();
                w.write_all(if line == "stop" { b"Stopped\n" as &[u8] } else { b"could not understand\n" }).unwrap();
                seen.push(line);
            }
            seen
        });
        let mut d = Dashboard::connect(&addr, Duration::from_secs(2)).unwrap();
        assert_eq!(d.greeting(), "Connected: Universal Robots Dashboard Server");
        assert_eq!(d.command("stop").unwrap(), "Stopped");
        d.send("bogus").unwrap();
        assert_eq!(d.reply().unwrap(), "could not understand");
        d.send("bogus").unwrap();
        assert_eq!(d.command("stop").unwrap(), "Stopped", "the reply owed to the send is read first");
        drop(d);
        assert_eq!(h.join().unwrap(), vec!["stop", "bogus", "bogus", "stop"]);
    }
}
