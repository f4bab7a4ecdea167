//! Canonical iceoryx2 service settings.
//!
//! iceoryx2 refuses to open a service whose settings are weaker than the
//! opener's requirements, and the *creator* fixes them. So every ndap process
//! (simulator, daemon, ndapctl, tests) opens services through these
//! functions: whoever starts first, the settings are the same, and the
//! command service always allows exactly one publisher.

use crate::wire::{
    ControlRequest, ControlResponse, JointCommand, RobotState, SimRequest, SimResponse, service,
};
use iceoryx2::prelude::*;
use iceoryx2::service::port_factory::{event, publish_subscribe, request_response};

/// The service flavour ndap uses: inter-process, single-threaded ports
/// (each port lives on the thread that created it; no internal locking).
pub type Ipc = ipc::Service;

pub type StateService = publish_subscribe::PortFactory<Ipc, RobotState, ()>;
pub type CommandService = publish_subscribe::PortFactory<Ipc, JointCommand, ()>;
pub type ControlService =
    request_response::PortFactory<Ipc, ControlRequest, (), ControlResponse, ()>;
pub type SimService = request_response::PortFactory<Ipc, SimRequest, (), SimResponse, ()>;
pub type StateEventService = event::PortFactory<Ipc>;

/// Error opening a service, with the service name for the message.
#[derive(Debug, thiserror::Error)]
#[error("cannot open iceoryx2 service '{service}': {detail}")]
pub struct OpenError {
    pub service: String,
    pub detail: String,
}

fn service_name(instance: &str, leaf: &str) -> Result<ServiceName, OpenError> {
    let name = service::name(instance, leaf);
    ServiceName::new(&name).map_err(|e| OpenError {
        service: name.clone(),
        detail: format!("{e:?}"),
    })
}

fn err(instance: &str, leaf: &str, e: impl core::fmt::Debug) -> OpenError {
    OpenError {
        service: service::name(instance, leaf),
        detail: format!("{e:?}"),
    }
}

/// Creates an iceoryx2 node named after its role (visible in iceoryx2's tools).
/// Signal handling is disabled: ndap processes install their own handlers.
pub fn node(role: &str) -> Result<Node<Ipc>, OpenError> {
    // iceoryx2 warns on stderr that it runs with its built-in default config
    // (there is no /etc/iceoryx2 file); that is intended here, so only its
    // errors are shown.
    set_log_level(LogLevel::Error);
    let name = NodeName::new(role).map_err(|e| err("-", role, e))?;
    NodeBuilder::new()
        .name(&name)
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<Ipc>()
        .map_err(|e| err("-", role, e))
}

/// A state stream: one publisher, a few subscribers, newest sample only
/// (a servo follows the latest value; a queue of old ones is worse than none).
fn stream_service<T: core::fmt::Debug + ZeroCopySend>(
    node: &Node<Ipc>,
    instance: &str,
    leaf: &str,
) -> Result<publish_subscribe::PortFactory<Ipc, T, ()>, OpenError> {
    node.service_builder(&service_name(instance, leaf)?)
        .publish_subscribe::<T>()
        .max_publishers(1)
        .max_subscribers(8)
        .subscriber_max_buffer_size(1)
        .history_size(0)
        .enable_safe_overflow(true)
        .open_or_create()
        .map_err(|e| err(instance, leaf, e))
}

/// `ndap/<instance>/state`: one publisher (the robot or simulator), a few
/// subscribers (daemon, loggers, tests).
pub fn state_service(node: &Node<Ipc>, instance: &str) -> Result<StateService, OpenError> {
    stream_service(node, instance, service::STATE)
}

/// `ndap/<instance>/command`: exactly one publisher, the daemon. A second
/// daemon or a rogue process cannot create a publisher while it runs.
pub fn command_service(node: &Node<Ipc>, instance: &str) -> Result<CommandService, OpenError> {
    stream_service(node, instance, service::COMMAND)
}

pub fn control_service(node: &Node<Ipc>, instance: &str) -> Result<ControlService, OpenError> {
    node.service_builder(&service_name(instance, service::CONTROL)?)
        .request_response::<ControlRequest, ControlResponse>()
        .max_servers(1)
        .max_clients(16)
        .open_or_create()
        .map_err(|e| err(instance, service::CONTROL, e))
}

pub fn sim_service(node: &Node<Ipc>, instance: &str) -> Result<SimService, OpenError> {
    node.service_builder(&service_name(instance, service::SIM)?)
        .request_response::<SimRequest, SimResponse>()
        .max_servers(1)
        .max_clients(16)
        .open_or_create()
        .map_err(|e| err(instance, service::SIM, e))
}

pub fn state_event_service(
    node: &Node<Ipc>,
    instance: &str,
) -> Result<StateEventService, OpenError> {
    node.service_builder(&service_name(instance, service::STATE_EVENT)?)
        .event()
        .max_notifiers(2)
        .max_listeners(8)
        .open_or_create()
        .map_err(|e| err(instance, service::STATE_EVENT, e))
}

/// `ndap/<instance>/command-event`: the daemon notifies after each command,
/// so a lockstep simulator waits without spinning.
pub fn command_event_service(
    node: &Node<Ipc>,
    instance: &str,
) -> Result<StateEventService, OpenError> {
    node.service_builder(&service_name(instance, service::COMMAND_EVENT)?)
        .event()
        .max_notifiers(2)
        .max_listeners(8)
        .open_or_create()
        .map_err(|e| err(instance, service::COMMAND_EVENT, e))
}

/// A subscriber to a state stream that hands out only the newest sample (a
/// servo follows the latest value; older ones are superseded) and notices
/// when the publisher changes (a restarted robot, simulator or daemon starts
/// its sequence numbers again).
pub struct NewestReader<T: core::fmt::Debug + ZeroCopySend + Copy + 'static> {
    subscriber: iceoryx2::port::subscriber::Subscriber<Ipc, T, ()>,
    source: Option<iceoryx2::identifiers::UniquePublisherId>,
}

/// A sample from [`NewestReader::take`].
#[derive(Debug, Clone, Copy)]
pub struct Newest<T> {
    pub value: T,
    /// It came from another publisher than the previous sample did.
    pub new_source: bool,
}

impl<T: core::fmt::Debug + ZeroCopySend + Copy + 'static> NewestReader<T> {
    pub fn new(subscriber: iceoryx2::port::subscriber::Subscriber<Ipc, T, ()>) -> Self {
        Self {
            subscriber,
            source: None,
        }
    }

    /// The newest sample since the last call, if any.
    pub fn take(&mut self) -> Option<Newest<T>> {
        let mut newest = None;
        while let Ok(Some(sample)) = self.subscriber.receive() {
            newest = Some((*sample.payload(), sample.header().publisher_id()));
        }
        let (value, source) = newest?;
        let new_source = self.source.is_some_and(|s| s != source);
        self.source = Some(source);
        Some(Newest { value, new_source })
    }
}
