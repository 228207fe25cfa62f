//! [`LocalServer`]: a `uav-env-server` child process for examples and tests.

use std::ffi::OsString;
use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, ChildStdout, Command, Stdio};
use std::sync::mpsc;
use std::time::Duration;

use crate::error::{ClientError, Result};

/// Name of the server binary.
pub const SERVER_BINARY: &str = "uav-env-server";

/// Environment variable naming the server binary to run, overriding the
/// search.
pub const SERVER_ENV: &str = "UAV_ENV_SERVER";

/// How [`LocalServer`] starts the server.
#[derive(Debug, Clone)]
pub struct LocalServerOptions {
    /// The binary to run; `None` searches for it (see
    /// [`LocalServer::find_binary`]).
    pub binary: Option<PathBuf>,
    /// Arguments appended after `--port 0 --host 127.0.0.1`, e.g.
    /// `["--max-sessions", "4"]`.
    pub extra_args: Vec<OsString>,
    /// How long to wait for the server to print its address.
    pub startup_timeout: Duration,
}

impl Default for LocalServerOptions {
    fn default() -> Self {
        Self {
            binary: None,
            extra_args: Vec::new(),
            startup_timeout: Duration::from_secs(10),
        }
    }
}

/// A `uav-env-server` running as a child process on an ephemeral loopback
/// port. Dropping it kills the process and waits for it to exit.
///
/// The server announces itself with one JSON line on stdout,
/// `{"listening":"127.0.0.1:54321","version":"0.1.0"}`; its logs go to
/// stderr, which the child inherits.
///
/// # Example
/// ```no_run
/// use uav_env_client::{Client, LocalServer};
///
/// # async fn run() -> Result<(), uav_env_client::ClientError> {
/// let server = LocalServer::start()?;
/// let client = Client::connect(server.addr()).await?;
/// println!("{:?}", client.server_info().await?.server_version);
/// # Ok(()) }
/// ```
#[derive(Debug)]
pub struct LocalServer {
    child: Child,
    binary: PathBuf,
    addr: String,
    version: Option<String>,
    metrics_addr: Option<String>,
}

impl LocalServer {
    /// Starts the server found by [`LocalServer::find_binary`] with default
    /// options. Blocks (at most the 10 s start-up timeout) until the server
    /// is listening.
    ///
    /// # Errors
    /// [`ClientError::ServerNotFound`], [`ClientError::Spawn`],
    /// [`ClientError::StartupTimeout`].
    pub fn start() -> Result<Self> {
        Self::start_with(LocalServerOptions::default())
    }

    /// Starts the server with `extra_args` appended to its command line.
    ///
    /// # Errors
    /// As [`LocalServer::start`].
    pub fn start_with_args<I, S>(extra_args: I) -> Result<Self>
    where
        I: IntoIterator<Item = S>,
        S: Into<OsString>,
    {
        Self::start_with(LocalServerOptions {
            extra_args: extra_args.into_iter().map(Into::into).collect(),
            ..LocalServerOptions::default()
        })
    }

    /// Starts the server as `options` say.
    ///
    /// # Errors
    /// As [`LocalServer::start`].
    pub fn start_with(options: LocalServerOptions) -> Result<Self> {
        let binary = match options.binary {
            Some(binary) => binary,
            None => Self::find_binary()?,
        };
        let spawn_error = |message: String| ClientError::Spawn {
            binary: binary.clone(),
            message,
        };
        let mut child = Command::new(&binary)
            .args(["--port", "0", "--host", "127.0.0.1"])
            .args(&options.extra_args)
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            .spawn()
            .map_err(|e| spawn_error(e.to_string()))?;
        let Some(stdout) = child.stdout.take() else {
            kill_and_wait(&mut child);
            return Err(spawn_error("no stdout pipe".to_owned()));
        };

        let line = match first_line(stdout, options.startup_timeout) {
            Ok(line) => line,
            Err(failure) => {
                kill_and_wait(&mut child);
                return Err(match failure {
                    NoLine::Timeout => ClientError::StartupTimeout {
                        binary,
                        after: options.startup_timeout,
                    },
                    NoLine::Failed(message) => spawn_error(message),
                });
            }
        };
        Self::from_announcement(child, binary, &line)
    }

    /// The running server `child` once it printed `line`, or why `line` is no announcement
    /// (with the exit status when the server exited).
    fn from_announcement(mut child: Child, binary: PathBuf, line: &str) -> Result<Self> {
        match parse_announcement(line) {
            Ok(Announcement {
                addr,
                version,
                metrics_addr,
            }) => Ok(Self {
                child,
                binary,
                addr,
                version,
                metrics_addr,
            }),
            Err(message) => {
                // An empty line means stdout closed: the server exited.
                let exited = if line.is_empty() {
                    match child.wait() {
                        Ok(status) => format!(" (it exited: {status})"),
                        Err(_) => String::new(),
                    }
                } else {
                    kill_and_wait(&mut child);
                    String::new()
                };
                Err(ClientError::Spawn {
                    binary,
                    message: format!("{message}{exited}"),
                })
            }
        }
    }

    /// The server's address, `127.0.0.1:PORT`, for [`crate::Client::connect`].
    #[must_use]
    pub fn addr(&self) -> &str {
        &self.addr
    }

    /// The server's address as a URL, `http://127.0.0.1:PORT`.
    #[must_use]
    pub fn url(&self) -> String {
        format!("http://{}", self.addr)
    }

    /// The address of its Prometheus endpoint (`host:port`, serving
    /// `/metrics`), if it was started with `--metrics-port`.
    #[must_use]
    pub fn metrics_addr(&self) -> Option<&str> {
        self.metrics_addr.as_deref()
    }

    /// The version the server announced, if any.
    #[must_use]
    pub fn version(&self) -> Option<&str> {
        self.version.as_deref()
    }

    /// The binary that is running.
    #[must_use]
    pub fn binary(&self) -> &Path {
        &self.binary
    }

    /// The child's process id.
    #[must_use]
    pub fn pid(&self) -> u32 {
        self.child.id()
    }

    /// Finds the server binary: the path in `UAV_ENV_SERVER`, else
    /// `uav-env-server` on `PATH`, else `target/release/uav-env-server` then
    /// `target/debug/uav-env-server` of this crate's workspace, else the same
    /// in the ancestors of the running executable's directory (which covers a
    /// binary beside an example or test in `target/<profile>/`).
    ///
    /// # Errors
    /// [`ClientError::ServerNotFound`] listing every path tried.
    pub fn find_binary() -> Result<PathBuf> {
        let candidates = candidate_paths();
        candidates
            .iter()
            .find(|p| p.is_file())
            .cloned()
            .ok_or(ClientError::ServerNotFound {
                searched: candidates,
            })
    }
}

impl Drop for LocalServer {
    fn drop(&mut self) {
        kill_and_wait(&mut self.child);
    }
}

/// Why no first line came from the server's stdout.
enum NoLine {
    /// None within the startup timeout.
    Timeout,
    /// Reading failed; the message says how.
    Failed(String),
}

/// The first line of `stdout` (empty if it closed first), waiting at most `timeout`. A thread
/// reads it, so the wait can time out, then keeps draining stdout so the server never blocks
/// on a full pipe.
fn first_line(stdout: ChildStdout, timeout: Duration) -> std::result::Result<String, NoLine> {
    let (tx, rx) = mpsc::channel();
    std::thread::Builder::new()
        .name("uav-env-server-stdout".to_owned())
        .spawn(move || {
            let mut reader = BufReader::new(stdout);
            let mut line = String::new();
            let first = reader.read_line(&mut line).map(|_| line);
            // The receiver may have given up already; nothing to do then.
            let _ = tx.send(first);
            let _ = std::io::copy(&mut reader, &mut std::io::sink());
        })
        .map_err(|e| NoLine::Failed(format!("cannot start the stdout reader: {e}")))?;
    match rx.recv_timeout(timeout) {
        Ok(Ok(line)) => Ok(line),
        Ok(Err(e)) => Err(NoLine::Failed(format!("reading its stdout failed: {e}"))),
        Err(mpsc::RecvTimeoutError::Timeout) => Err(NoLine::Timeout),
        Err(mpsc::RecvTimeoutError::Disconnected) => {
            Err(NoLine::Failed("the stdout reader stopped".to_owned()))
        }
    }
}

fn kill_and_wait(child: &mut Child) {
    // Errors mean the process has already exited; waiting reaps it either way.
    let _ = child.kill();
    let _ = child.wait();
}

/// The binary search order of [`LocalServer::find_binary`].
fn candidate_paths() -> Vec<PathBuf> {
    let exe = format!("{SERVER_BINARY}{}", std::env::consts::EXE_SUFFIX);
    let mut paths = Vec::new();
    if let Some(path) = std::env::var_os(SERVER_ENV).filter(|p| !p.is_empty()) {
        // An explicit choice is the only candidate: silently falling back to
        // another binary would hide a typo.
        return vec![PathBuf::from(path)];
    }
    if let Some(path) = std::env::var_os("PATH") {
        paths.extend(std::env::split_paths(&path).map(|dir| dir.join(&exe)));
    }
    let profiles = |root: &Path| {
        [
            root.join("target").join("release").join(&exe),
            root.join("target").join("debug").join(&exe),
        ]
    };
    if let Some(dir) = std::env::var_os("CARGO_TARGET_DIR") {
        let dir = PathBuf::from(dir);
        paths.push(dir.join("release").join(&exe));
        paths.push(dir.join("debug").join(&exe));
    }
    // clients/rust -> the workspace root two levels up; walking all ancestors
    // also covers the crate being used outside this workspace layout.
    let manifest_dir = Path::new(env!("CARGO_MANIFEST_DIR"));
    for root in manifest_dir.ancestors() {
        if root.join("Cargo.lock").is_file() || root.join("target").is_dir() {
            paths.extend(profiles(root));
        }
    }
    if let Ok(current) = std::env::current_exe() {
        for dir in current.ancestors().skip(1) {
            paths.push(dir.join(&exe));
            paths.extend(profiles(dir));
        }
    }
    let mut seen = std::collections::HashSet::new();
    paths.retain(|p| seen.insert(p.clone()));
    paths
}

/// What the server's first stdout line says.
#[derive(Debug, PartialEq, Eq)]
struct Announcement {
    addr: String,
    version: Option<String>,
    metrics_addr: Option<String>,
}

/// Parses `{"listening":"HOST:PORT","version":"X","metrics":"HOST:PORT"}`
/// (`metrics` only with `--metrics-port`).
fn parse_announcement(line: &str) -> std::result::Result<Announcement, String> {
    let value: serde_json::Value = serde_json::from_str(line.trim()).map_err(|e| {
        format!("its first stdout line is not the JSON announcement ({e}): {line:?}")
    })?;
    let addr = value
        .get("listening")
        .and_then(serde_json::Value::as_str)
        .ok_or_else(|| format!("its announcement has no \"listening\" address: {line:?}"))?;
    let text = |key: &str| {
        value
            .get(key)
            .and_then(serde_json::Value::as_str)
            .map(str::to_owned)
    };
    Ok(Announcement {
        addr: addr.to_owned(),
        version: text("version"),
        metrics_addr: text("metrics"),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_the_announcement() {
        assert_eq!(
            parse_announcement("{\"listening\":\"127.0.0.1:54321\",\"version\":\"0.1.0\"}\n"),
            Ok(Announcement {
                addr: "127.0.0.1:54321".to_owned(),
                version: Some("0.1.0".to_owned()),
                metrics_addr: None,
            })
        );
        assert_eq!(
            parse_announcement(
                "{\"listening\":\"127.0.0.1:1\",\"metrics\":\"127.0.0.1:2\",\"version\":\"0.1.0\"}"
            )
            .map(|a| a.metrics_addr),
            Ok(Some("127.0.0.1:2".to_owned()))
        );
        assert!(parse_announcement("").is_err());
        assert!(parse_announcement("listening on 127.0.0.1:1").is_err());
        assert!(parse_announcement("{\"version\":\"0.1.0\"}").is_err());
    }

    #[test]
    fn searches_the_workspace_target_dir() {
        if std::env::var_os(SERVER_ENV).is_some() {
            return;
        }
        let paths = candidate_paths();
        let root = Path::new(env!("CARGO_MANIFEST_DIR"))
            .ancestors()
            .nth(2)
            .map(Path::to_path_buf);
        let release = root.map(|r| r.join("target/release").join(SERVER_BINARY));
        assert!(release.is_some_and(|r| paths.contains(&r)), "{paths:?}");
    }
}
