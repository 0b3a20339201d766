//! `fame serve`: its options and the browser UI's server over the simulated (or a real) H12.

use std::path::PathBuf;

use anyhow::Result;
use clap::Parser;

/// `fame serve`'s options (also parsed alone for the no-subcommand default).
#[derive(Parser)]
pub struct ServeArgs {
    /// Address to listen on.
    #[arg(long, default_value = "127.0.0.1:8080")]
    addr: std::net::SocketAddr,
    /// A folder of Unitree's STL meshes (e.g. ../shared/h1_2/meshes) to draw the links with.
    #[arg(long)]
    meshes: Option<PathBuf>,
    /// Folder of policy bundles to offer.
    #[arg(long, default_value = "policies")]
    policies: PathBuf,
    /// A bundle outside --policies to offer as well: NAME=DIR, or a path (its folder names it);
    /// repeatable.
    #[arg(long = "bundle")]
    bundles: Vec<String>,
    /// Controller at start (default: fame, else the best bundle present, else com_balance).
    #[arg(long)]
    controller: Option<String>,
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// The joint model (armature, damping, friction): `project`, `menagerie`, `unitree_mujoco`
    /// (assets/joint_models.toml) or a .toml file of one set (`fame identify`'s). The simulator
    /// applies it; the estimator assumes it (on a real robot only the latter).
    #[arg(long, default_value = "project", value_parser = parse_joint_model)]
    joint_model: fame::model::JointModel,
    /// Log to Rerun: connect[=HOST:PORT] (a running viewer), save=FILE.rrd, or spawn.
    #[arg(long)]
    rerun: Option<fame::rerun_log::RerunTarget>,
    /// Folder for the UI's recordings (record button).
    #[arg(long, default_value = "recordings")]
    recordings: PathBuf,
    /// A recording stops by itself after this many seconds ...
    #[arg(long, default_value_t = 600.0)]
    recording_max_s: f64,
    /// ... or once its file is this large, MB.
    #[arg(long, default_value_t = 500.0)]
    recording_max_mb: f64,
    /// The control token (default: a random one, printed in the control URL; required to bind an
    /// address other than loopback). Viewers without it only watch. On the command line it is
    /// visible to every user of the machine (`ps`): prefer --token-file or FAME_TOKEN.
    #[arg(long, env = "FAME_TOKEN", hide_env_values = true, conflicts_with = "token_file")]
    token: Option<String>,
    /// A file holding the control token (its first line; e.g. made with `openssl rand -hex 16`).
    #[arg(long)]
    token_file: Option<PathBuf>,
    /// Serve HTTPS and WSS with this certificate chain (PEM) ...
    #[arg(long, requires = "tls_key")]
    tls_cert: Option<PathBuf>,
    /// ... and this private key (PEM).
    #[arg(long, requires = "tls_cert")]
    tls_key: Option<PathBuf>,
    /// The security log on stderr: `text` (a line per event) or `json` (an object per line).
    #[arg(long, default_value = "text")]
    log_format: fame::serve::audit::LogFormat,
    /// Host names besides the bound address and localhost under which browsers reach the server
    /// (e.g. the machine's name on a lab network).
    #[arg(long = "allow-host", value_delimiter = ',')]
    allowed_hosts: Vec<String>,
    #[command(flatten)]
    robot: super::RobotArgs,
}

impl From<ServeArgs> for fame::serve::ServeOptions {
    fn from(a: ServeArgs) -> Self {
        fame::serve::ServeOptions {
            addr: a.addr,
            meshes: a.meshes,
            bundles: a.bundles,
            policies: a.policies,
            controller: a.controller,
            seed: a.seed,
            rerun: a.rerun,
            recordings: a.recordings,
            recording_cap: (a.recording_max_s, (a.recording_max_mb * 1e6) as u64),
            token: a.token,
            allowed_hosts: a.allowed_hosts,
            joint_model: a.joint_model,
            tls: a.tls_cert.zip(a.tls_key),
            robot: a
                .robot
                .dds()
                .map_or(fame::backends::RobotChoice::Simulated(a.robot.physics), fame::backends::RobotChoice::Dds),
        }
    }
}

pub fn run(mut args: ServeArgs) -> Result<()> {
    if let Some(dir) = &args.meshes {
        anyhow::ensure!(dir.is_dir(), "--meshes {}: no such folder", dir.display());
    }
    args.policies = super::find_policies(args.policies);
    fame::serve::audit::init(args.log_format);
    if let Some(file) = &args.token_file {
        args.token = Some(read_token_file(file)?);
    } else if args.token.is_some() && std::env::var("FAME_TOKEN").ok() != args.token {
        eprintln!(
            "fame serve: warning: a token given with --token is visible to every user of this machine (ps); \
             pass it with --token-file FILE or FAME_TOKEN instead"
        );
    }
    fame::serve::run(args.into())
}

/// The token from `--token-file`: the first line, trimmed; a file others may read is used but
/// warned about.
fn read_token_file(file: &std::path::Path) -> Result<String> {
    let text = std::fs::read_to_string(file).map_err(|e| anyhow::anyhow!("--token-file {}: {e}", file.display()))?;
    let token = text.lines().next().unwrap_or("").trim().to_string();
    anyhow::ensure!(!token.is_empty(), "--token-file {}: the file is empty", file.display());
    use std::os::unix::fs::PermissionsExt;
    if std::fs::metadata(file).is_ok_and(|m| m.permissions().mode() & 0o077 != 0) {
        eprintln!("fame serve: warning: {} may be read by other users (chmod 600 it)", file.display());
    }
    Ok(token)
}

/// `--joint-model`: a named set or a file, read now so that a wrong name stops the command.
pub fn parse_joint_model(name: &str) -> Result<fame::model::JointModel, String> {
    fame::model::JointModel::named(name)
}
