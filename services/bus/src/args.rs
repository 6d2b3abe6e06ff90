//! The Zenoh flags every wrenchflow binary takes, as Zenoh's own examples spell them.

use zenoh::config::WhatAmI;
use zenoh::Config;

#[derive(clap::ValueEnum, Clone, Copy, PartialEq, Eq, Debug, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Mode {
    Peer,
    Client,
    Router,
}

#[derive(clap::Args, Clone, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ZenohArgs {
    /// A Zenoh configuration file (JSON5).
    #[arg(short = 'c', long = "config", value_name = "FILE")]
    pub zenoh_config: Option<String>,
    /// The Zenoh session mode [default: peer].
    #[arg(short = 'm', long, value_enum)]
    pub mode: Option<Mode>,
    /// Endpoints to connect to, e.g. tcp/127.0.0.1:7447 (repeatable).
    #[arg(short = 'e', long = "connect", value_name = "ENDPOINT")]
    pub connect: Vec<String>,
    /// Endpoints to listen on, e.g. tcp/127.0.0.1:7448 (repeatable).
    #[arg(short = 'l', long = "listen", value_name = "ENDPOINT")]
    pub listen: Vec<String>,
    /// Disable multicast scouting (use explicit endpoints only).
    #[arg(long)]
    pub no_multicast_scouting: bool,
    /// Arbitrary Zenoh config changes as KEY:VALUE (VALUE is JSON5), repeatable.
    #[arg(long, value_name = "KEY:VALUE")]
    pub cfg: Vec<String>,
}

/// The hub of a graph `wrenchflow up` starts on this machine with its defaults: where the
/// tools look when no endpoint and no config file is given, as Zenoh's own tools look for
/// a local router.
pub const LOCAL_HUB_PORT: u16 = 17447;

impl ZenohArgs {
    /// A tool's session: as given, or — with neither `-e` nor `-c` — also connecting to
    /// the local graph's hub (`tcp/127.0.0.1:17447`), scouting as before.
    pub fn or_local_hub(mut self) -> Self {
        if self.zenoh_config.is_none() && self.connect.is_empty() {
            self.connect.push(format!("tcp/127.0.0.1:{LOCAL_HUB_PORT}"));
        }
        self
    }

    /// Loopback peer on explicit endpoints, no scouting: what tests and `demo` use.
    pub fn loopback(listen: &[String], connect: &[String]) -> Self {
        ZenohArgs {
            mode: Some(Mode::Peer),
            listen: listen.to_vec(),
            connect: connect.to_vec(),
            no_multicast_scouting: true,
            ..Default::default()
        }
    }

    /// The flags as command-line arguments, to pass on to a child process.
    pub fn to_cli(&self) -> Result<Vec<String>, wrenchflow_core::stage::StageError> {
        wrenchflow_core::stage::to_argv(self)
    }

    pub fn to_config(&self) -> anyhow::Result<Config> {
        let mut config = match &self.zenoh_config {
            Some(path) => Config::from_file(path).map_err(|e| anyhow::anyhow!("Zenoh config file {path}: {e}"))?,
            None => Config::default(),
        };
        let set = |config: &mut Config, key: &str, value: String| -> anyhow::Result<()> {
            config.insert_json5(key, &value).map_err(|e| anyhow::anyhow!("Zenoh config {key} = {value}: {e}"))
        };
        if let Some(mode) = self.mode {
            let w = match mode {
                Mode::Peer => WhatAmI::Peer,
                Mode::Client => WhatAmI::Client,
                Mode::Router => WhatAmI::Router,
            };
            set(&mut config, "mode", format!("\"{w}\""))?;
        }
        if !self.connect.is_empty() {
            set(&mut config, "connect/endpoints", serde_json::to_string(&self.connect)?)?;
        }
        if !self.listen.is_empty() {
            set(&mut config, "listen/endpoints", serde_json::to_string(&self.listen)?)?;
        }
        if self.no_multicast_scouting {
            set(&mut config, "scouting/multicast/enabled", "false".to_string())?;
        }
        for kv in &self.cfg {
            let (k, v) = kv.split_once(':').ok_or_else(|| anyhow::anyhow!("--cfg {kv}: expected KEY:VALUE"))?;
            set(&mut config, k, v.to_string())?;
        }
        Ok(config)
    }
}

/// A command's end: an error is one line on stderr (`error: what: why`) and exit code 1.
/// Not `main() -> Result`, which prints the error's Debug form — with a stack backtrace
/// whenever RUST_BACKTRACE is set, for what is a user's error (a missing file, a bad
/// column); a bug still panics with its backtrace.
pub fn exit_code(result: anyhow::Result<()>) -> std::process::ExitCode {
    match result {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {}", one_line(&format!("{e:#}")));
            std::process::ExitCode::FAILURE
        }
    }
}

/// A message folded onto one line: a parser's source snippet (`2 | [[joint`, `|   ^`,
/// as TOML's errors carry) is dropped, the other lines joined.
pub fn one_line(message: &str) -> String {
    let snippet = |l: &str| l.trim_start_matches(|c: char| c.is_ascii_digit()).trim_start().starts_with('|');
    message.lines().map(str::trim).filter(|l| !l.is_empty() && !snippet(l)).collect::<Vec<_>>().join(": ")
}

/// Logs through `tracing`, filtered by RUST_LOG (default: info).
pub fn init_tracing() {
    let filter =
        tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info,zenoh=warn"));
    let _ = tracing_subscriber::fmt().with_env_filter(filter).with_writer(std::io::stderr).try_init();
}

#[cfg(test)]
mod tests {
    #[test]
    fn a_toml_error_folds_onto_one_line() {
        let m =
            "bad.toml: TOML parse error at line 2, column 8\n  |\n2 | [[joint\n  |        ^\ninvalid table header\nexpected `.`, `]]`\n";
        assert_eq!(super::one_line(m), "bad.toml: TOML parse error at line 2, column 8: invalid table header: expected `.`, `]]`");
    }
}
