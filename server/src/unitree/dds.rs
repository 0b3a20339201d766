//! The two low-level topics on a DDS domain, as Unitree's SDKs set them up: best-effort, keep
//! the last sample (a late state is worth nothing, a retransmitted command is dangerous),
//! volatile. On the robot DDS runs on domain 0 over the NIC wired to it; Unitree's simulator
//! bridges (and `fame virtual-h12`) use domain 1 on loopback.

use std::net::IpAddr;

use rustdds::no_key::{DataReader, DataWriter};
use rustdds::policy::{Durability, History};
use rustdds::{
    CDRDeserializerAdapter, CDRSerializerAdapter, DomainParticipant, DomainParticipantBuilder, QosPolicyBuilder,
    TopicKind,
};
use serde::Serialize;
use serde::de::DeserializeOwned;

use super::messages::{LOW_CMD_TOPIC, LOW_CMD_TYPE, LOW_STATE_TOPIC, LOW_STATE_TYPE, LowCmd, LowState};

/// Where to talk: the DDS domain and the network interface (by name, e.g. `eth0`, `lo`).
#[derive(Clone, Debug, PartialEq)]
pub struct DdsConfig {
    /// DDS domain id (0: the robot, 1: Unitree's simulators and `fame virtual-h12`).
    pub domain: u16,
    /// Network interface to use, by name (none: every interface).
    pub interface: Option<String>,
}

impl DdsConfig {
    /// Domain 1 on loopback: the simulated robot.
    pub fn loopback() -> DdsConfig {
        DdsConfig { domain: 1, interface: Some("lo".into()) }
    }
}

/// Why the DDS link could not be opened or written.
#[derive(Debug, thiserror::Error)]
pub enum DdsError {
    /// No interface of that name (first) has an IPv4 address; the second lists those that do.
    #[error("no network interface `{0}` with an IPv4 address (have: {1})")]
    NoInterface(String, String),
    /// rustdds failed (its error, in words).
    #[error("DDS: {0}")]
    Dds(String),
}

fn dds<E: std::fmt::Debug>(e: E) -> DdsError {
    DdsError::Dds(format!("{e:?}"))
}

/// The IPv4 addresses of the interface named `name`.
fn interface_addresses(name: &str) -> Result<Vec<IpAddr>, DdsError> {
    let interfaces = netdev::get_interfaces();
    let found: Vec<IpAddr> = interfaces
        .iter()
        .filter(|i| i.name == name)
        .flat_map(|i| i.ipv4.iter().map(|net| IpAddr::V4(net.addr())))
        .collect();
    if found.is_empty() {
        let names: Vec<String> = interfaces.iter().filter(|i| !i.ipv4.is_empty()).map(|i| i.name.clone()).collect();
        return Err(DdsError::NoInterface(name.to_string(), names.join(", ")));
    }
    Ok(found)
}

/// One side of the low-level link: writes `W` on its topic, reads `R` on the other.
pub struct Link<W: Serialize + 'static, R: DeserializeOwned + 'static> {
    writer: DataWriter<W, CDRSerializerAdapter<W>>,
    reader: DataReader<R, CDRDeserializerAdapter<R>>,
    // Dropped last: the participant owns the sockets and the event loop.
    _participant: DomainParticipant,
}

/// The controller's side: commands out, states in.
pub type ControllerLink = Link<LowCmd, LowState>;
/// The robot's side: states out, commands in.
pub type RobotLink = Link<LowState, LowCmd>;

impl<W: Serialize + 'static, R: DeserializeOwned + 'static> Link<W, R> {
    fn open(config: &DdsConfig, write: (&str, &str), read: (&str, &str)) -> Result<Link<W, R>, DdsError> {
        let mut builder = DomainParticipantBuilder::new(config.domain);
        if let Some(name) = &config.interface {
            builder = builder.with_only_networks(interface_addresses(name)?);
        }
        let participant = builder.build().map_err(dds)?;
        let qos = QosPolicyBuilder::new()
            .best_effort()
            .durability(Durability::Volatile)
            .history(History::KeepLast { depth: 1 })
            .build();
        let write_topic =
            participant.create_topic(write.0.to_string(), write.1.to_string(), &qos, TopicKind::NoKey).map_err(dds)?;
        let read_topic =
            participant.create_topic(read.0.to_string(), read.1.to_string(), &qos, TopicKind::NoKey).map_err(dds)?;
        let writer = participant
            .create_publisher(&qos)
            .map_err(dds)?
            .create_datawriter_no_key_cdr::<W>(&write_topic, None)
            .map_err(dds)?;
        let reader = participant
            .create_subscriber(&qos)
            .map_err(dds)?
            .create_datareader_no_key_cdr::<R>(&read_topic, None)
            .map_err(dds)?;
        Ok(Link { writer, reader, _participant: participant })
    }

    /// Publishes `message` on the link's outgoing topic.
    pub fn write(&self, message: W) -> Result<(), DdsError> {
        self.writer.write(message, None).map_err(|e| DdsError::Dds(format!("write: {}", e)))
    }

    /// Every message that arrived since the last call, oldest first (a sample that does not
    /// decode is skipped: rustdds reports it as an error and the next one is read).
    pub fn take_all(&mut self) -> Vec<R> {
        let mut out = Vec::new();
        // Bounded: a flood of samples cannot keep the caller here.
        for _ in 0..1024 {
            match self.reader.take_next_sample() {
                Ok(Some(sample)) => out.push(sample.into_value()),
                Ok(None) => break,
                Err(_) => continue,
            }
        }
        out
    }
}

impl ControllerLink {
    /// `fame serve --robot dds`: writes rt/lowcmd, reads rt/lowstate.
    pub fn controller(config: &DdsConfig) -> Result<ControllerLink, DdsError> {
        Link::open(config, (LOW_CMD_TOPIC, LOW_CMD_TYPE), (LOW_STATE_TOPIC, LOW_STATE_TYPE))
    }
}

impl RobotLink {
    /// The robot (`fame virtual-h12`): writes rt/lowstate, reads rt/lowcmd.
    pub fn robot(config: &DdsConfig) -> Result<RobotLink, DdsError> {
        Link::open(config, (LOW_STATE_TOPIC, LOW_STATE_TYPE), (LOW_CMD_TOPIC, LOW_CMD_TYPE))
    }
}
