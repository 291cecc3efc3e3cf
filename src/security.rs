//! The command line's security and durability switches, shared by every process: which
//! tokens a server accepts and a client presents, TLS files, the server's limits, and the
//! memory server's data directory.

use anyhow::{bail, Result};
use hec_proto::security::{read_token, ClientSecurity, Gate, ServerSecurity};
use std::path::PathBuf;
use std::time::Duration;

/// What a client presents: tokens and the TLS trust (flattened into `actor` and `query`,
/// and into [`SecurityArgs`] for the servers, which are clients of each other too).
#[derive(clap::Args, Debug, Clone, Default)]
pub struct ClientArgs {
    /// File holding the write token: servers require it for every write (push, insert,
    /// sample, re-plan); clients present it. Unset: no authentication.
    #[arg(long, env = "HEC_TOKEN_FILE")]
    pub token_file: Option<PathBuf>,
    /// File holding the read-only token: servers accept it for queries and parameter
    /// subscriptions only; `hec query` presents it when given.
    #[arg(long, env = "HEC_READ_TOKEN_FILE")]
    pub read_token_file: Option<PathBuf>,
    /// Clients: PEM certificate of the CA to trust; set, connections use TLS.
    #[arg(long, env = "HEC_TLS_CA")]
    pub tls_ca: Option<PathBuf>,
    /// Clients: the name the server's certificate must carry (default: the address's host).
    #[arg(long, env = "HEC_TLS_DOMAIN")]
    pub tls_domain: Option<String>,
}

impl ClientArgs {
    fn tokens(&self) -> Result<(Option<String>, Option<String>)> {
        let write = self.token_file.as_deref().map(read_token).transpose()?;
        let read = self
            .read_token_file
            .as_deref()
            .map(read_token)
            .transpose()?;
        Ok((write, read))
    }

    /// What a client presents: the write token (actors, the learner).
    pub fn client(&self) -> Result<ClientSecurity> {
        let (write, _) = self.tokens()?;
        Ok(ClientSecurity {
            token: write,
            tls_ca: self.tls_ca.clone(),
            tls_domain: self.tls_domain.clone(),
        })
    }

    /// What a reading client presents: the read token if given, else the write token.
    pub fn reader(&self) -> Result<ClientSecurity> {
        let (write, read) = self.tokens()?;
        Ok(ClientSecurity {
            token: read.or(write),
            tls_ca: self.tls_ca.clone(),
            tls_domain: self.tls_domain.clone(),
        })
    }
}

/// Tokens, TLS and limits of a server (flattened into `memory-server` and `learner`).
#[derive(clap::Args, Debug, Clone, Default)]
pub struct SecurityArgs {
    /// The tokens (the ones this server accepts, and presents as a client) and the TLS trust.
    #[command(flatten)]
    pub client: ClientArgs,
    /// Servers: PEM certificate chain; with --tls-key the server speaks only TLS.
    #[arg(long, env = "HEC_TLS_CERT", requires = "tls_key")]
    pub tls_cert: Option<PathBuf>,
    /// Servers: PEM private key of --tls-cert.
    #[arg(long, env = "HEC_TLS_KEY", requires = "tls_cert")]
    pub tls_key: Option<PathBuf>,
    /// Servers: largest message accepted or sent, in MiB.
    #[arg(long, default_value_t = 64)]
    pub max_message_mib: usize,
    /// Servers: concurrent calls one client connection may hold open.
    #[arg(long, default_value_t = 256)]
    pub max_streams: u32,
    /// Servers: seconds a unary call may take before DEADLINE_EXCEEDED.
    #[arg(long, default_value_t = 60.0)]
    pub deadline_s: f64,
    /// Servers: seconds between HTTP/2 pings; a peer silent for twice this is dropped.
    #[arg(long, default_value_t = 10.0)]
    pub keepalive_s: f64,
    /// Servers: open client connections at most; further ones are closed when accepted.
    #[arg(long, default_value_t = 4096)]
    pub max_connections: usize,
    /// Servers: open connections from one client IP address at most; further ones from it are
    /// closed when accepted (the others' connections are not affected).
    #[arg(long, default_value_t = 1024)]
    pub max_connections_per_address: usize,
    /// Servers: seconds a new connection may take to send its first bytes (the HTTP/2
    /// preface, or the TLS hello) before it is closed.
    #[arg(long, default_value_t = 5.0)]
    pub first_bytes_s: f64,
    /// Servers: seconds a connection may hold no call before it is closed (HTTP/2 pings do
    /// not count).
    #[arg(long, default_value_t = 120.0)]
    pub idle_s: f64,
    /// Servers: largest message of the methods that carry no data (queries, sampling
    /// requests, health, reflection), in KiB; Insert, Push and Replan take --max-message-mib.
    #[arg(long, default_value_t = 1024)]
    pub max_query_message_kib: usize,
    /// Servers: MiB of request messages being received at once over all calls; past it,
    /// stalled messages are failed first, then the call that does not fit
    /// (RESOURCE_EXHAUSTED). At least --max-message-mib, which is the default.
    #[arg(long)]
    pub max_receiving_mib: Option<usize>,
    /// Servers: seconds the server waits for the rest of a request message once its first
    /// byte arrived (DEADLINE_EXCEEDED after).
    #[arg(long, default_value_t = 20.0)]
    pub message_receive_s: f64,
    /// Servers: MiB of SampleStream replies sampled ahead of their readers, over all streams
    /// (a slow or stopped reader waits for its share). At least --max-message-mib; default
    /// four times it.
    #[arg(long)]
    pub max_streamed_mib: Option<usize>,
}

impl SecurityArgs {
    /// What a server enforces.
    pub fn server(&self) -> Result<ServerSecurity> {
        let (write, read) = self.client.tokens()?;
        if read.is_some() && write.is_none() {
            bail!("--read-token-file needs --token-file too (without a write token nothing is authenticated)");
        }
        if read.is_some() && read == write {
            bail!("--token-file and --read-token-file hold the same token: the read token could write; give the read-only role a token of its own");
        }
        if [
            self.deadline_s,
            self.keepalive_s,
            self.first_bytes_s,
            self.idle_s,
            self.message_receive_s,
        ]
        .iter()
        .any(|v| !v.is_finite() || *v <= 0.0)
        {
            bail!("--deadline-s, --keepalive-s, --first-bytes-s, --idle-s and --message-receive-s must be positive");
        }
        if self.max_query_message_kib == 0
            || self.max_query_message_kib > self.max_message_mib << 10
        {
            bail!("--max-query-message-kib must be 1 to --max-message-mib × 1024");
        }
        let max_receiving_mib = self.max_receiving_mib.unwrap_or(self.max_message_mib);
        if max_receiving_mib < self.max_message_mib {
            bail!(
                "--max-receiving-mib ({max_receiving_mib}) must be at least --max-message-mib ({}): a largest message could never be received",
                self.max_message_mib
            );
        }
        if self.max_connections == 0 || self.max_connections_per_address == 0 {
            bail!("--max-connections and --max-connections-per-address must be at least 1");
        }
        if self.max_message_mib == 0 || self.max_message_mib > 1024 {
            bail!("--max-message-mib must be 1 to 1024");
        }
        let max_streamed_mib = self.max_streamed_mib.unwrap_or(4 * self.max_message_mib);
        if max_streamed_mib < self.max_message_mib {
            bail!(
                "--max-streamed-mib ({max_streamed_mib}) must be at least --max-message-mib ({}): a largest reply could never be streamed",
                self.max_message_mib
            );
        }
        Ok(ServerSecurity {
            gate: Gate::new(write, read),
            tls: self.tls_cert.clone().zip(self.tls_key.clone()),
            max_message_bytes: self.max_message_mib << 20,
            max_streams_per_connection: self.max_streams.max(1),
            deadline: Duration::from_secs_f64(self.deadline_s),
            keepalive: Duration::from_secs_f64(self.keepalive_s),
            connections: hec_proto::accept::ConnectionLimits {
                max_connections: self.max_connections,
                first_bytes: Duration::from_secs_f64(self.first_bytes_s),
                idle: Duration::from_secs_f64(self.idle_s),
                max_per_address: self.max_connections_per_address,
            },
            receive: hec_proto::receive::ReceiveLimits {
                max_message: self.max_message_mib << 20,
                max_query_message: self.max_query_message_kib << 10,
                max_receiving: max_receiving_mib << 20,
                message_timeout: Duration::from_secs_f64(self.message_receive_s),
            },
            max_streamed_bytes: max_streamed_mib << 20,
        })
    }

    /// What a client presents: the write token (the learner towards the memory).
    pub fn client(&self) -> Result<ClientSecurity> {
        self.client.client()
    }

    /// What a reading client presents: the read token if given, else the write token.
    pub fn reader(&self) -> Result<ClientSecurity> {
        self.client.reader()
    }
}

/// The memory server's data directory and snapshot schedule.
#[derive(clap::Args, Debug, Clone, Default)]
pub struct PersistArgs {
    /// Keep the memory in this directory: snapshots plus a log of every acknowledged chunk,
    /// recovered on start. Unset: the memory lives in RAM only.
    #[arg(long, env = "HEC_DATA_DIR")]
    pub data_dir: Option<PathBuf>,
    /// When an acknowledgement is sent: `sync` (after fsync) or `buffered` (after the write
    /// reaches the OS: survives kill -9, not a power loss).
    #[arg(long, default_value = "sync")]
    pub durability: String,
    /// Snapshot after this many inserted transitions (the log replayed at a restart is at
    /// most this long).
    #[arg(long, default_value_t = 1_000_000)]
    pub snapshot_every: u64,
    /// ... or after this many seconds with anything new.
    #[arg(long, default_value_t = 60.0)]
    pub snapshot_seconds: f64,
    /// Snapshots kept.
    #[arg(long, default_value_t = 2)]
    pub keep_snapshots: usize,
    /// Start even when damaged log records mean acknowledged chunks are lost: everything
    /// else is recovered and the loss counted (Stats, metrics). Without it such a start is
    /// refused, naming the damage.
    #[arg(long)]
    pub allow_data_loss: bool,
}

impl PersistArgs {
    /// The persistence settings, if a data directory was given.
    pub fn config(&self) -> Result<Option<hec_memory::PersistConfig>> {
        let Some(dir) = &self.data_dir else {
            return Ok(None);
        };
        let durability = match self.durability.as_str() {
            "sync" => hec_memory::Durability::Sync,
            "buffered" => hec_memory::Durability::Buffered,
            other => bail!("unknown --durability `{other}` (expected sync or buffered)"),
        };
        if self.snapshot_every == 0
            || self.snapshot_seconds.is_nan()
            || self.snapshot_seconds <= 0.0
            || self.keep_snapshots == 0
        {
            bail!("--snapshot-every, --snapshot-seconds and --keep-snapshots must be positive");
        }
        Ok(Some(hec_memory::PersistConfig {
            dir: dir.clone(),
            durability,
            snapshot_every: self.snapshot_every,
            snapshot_seconds: self.snapshot_seconds,
            keep: self.keep_snapshots,
            allow_data_loss: self.allow_data_loss,
        }))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn args(dir: &std::path::Path, write: &str, read: &str) -> SecurityArgs {
        let (w, r) = (dir.join("write"), dir.join("read"));
        std::fs::write(&w, write).unwrap();
        std::fs::write(&r, read).unwrap();
        // The command line's defaults, as a server started without flags has them.
        #[derive(clap::Parser)]
        struct Cli {
            #[command(flatten)]
            security: SecurityArgs,
        }
        let mut a = <Cli as clap::Parser>::parse_from(["hec"]).security;
        a.client.token_file = Some(w);
        a.client.read_token_file = Some(r);
        a
    }

    #[test]
    fn the_receive_budget_follows_the_message_limit_unless_set() {
        #[derive(clap::Parser)]
        struct Cli {
            #[command(flatten)]
            security: SecurityArgs,
        }
        let parse = |args: &[&str]| {
            <Cli as clap::Parser>::parse_from(std::iter::once("hec").chain(args.iter().copied()))
                .security
                .server()
        };
        let s = parse(&["--max-message-mib", "128"]).unwrap();
        assert_eq!(s.receive.max_receiving, 128 << 20);
        assert_eq!(parse(&[]).unwrap().receive.max_receiving, 64 << 20);
        let e = parse(&["--max-receiving-mib", "32"])
            .unwrap_err()
            .to_string();
        assert!(e.contains("at least --max-message-mib"), "{e}");
    }

    #[test]
    fn one_token_for_both_roles_is_refused() {
        let dir = std::env::temp_dir().join(format!("hec-security-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let e = args(&dir, "same-token-0123456789", "same-token-0123456789")
            .server()
            .unwrap_err()
            .to_string();
        assert!(e.contains("same token"), "{e}");
        // The same token in two files, one with a trailing newline, is the same token.
        let e = args(&dir, "same-token-0123456789\n", "same-token-0123456789")
            .server()
            .unwrap_err()
            .to_string();
        assert!(e.contains("same token"), "{e}");
        args(&dir, "write-token-0123456789", "read-token-0123456789")
            .server()
            .expect("two tokens");
        let _ = std::fs::remove_dir_all(&dir);
    }
}
