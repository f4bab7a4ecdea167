//! The simulator's iceoryx2 ports: it publishes RobotState, subscribes to
//! JointCommand, serves the sim request-response service, and notifies the
//! state event after each publication.

use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::server::Server;
use iceoryx2::prelude::*;
use ndap_rt::ipc::{self, Ipc, Newest, NewestReader, OpenError};
use ndap_rt::wire::{JointCommand, RobotState, SimRequest, SimResponse};

pub struct SimPorts {
    // Ports borrow nothing from the node, but the node must outlive them for
    // iceoryx2's dead-node cleanup to attribute them to this process.
    state_pub: Publisher<Ipc, RobotState, ()>,
    commands: NewestReader<JointCommand>,
    sim_server: Server<Ipc, SimRequest, (), SimResponse, ()>,
    state_event: Notifier<Ipc>,
    command_event: Listener<Ipc>,
    _node: Node<Ipc>,
}

#[derive(Debug, thiserror::Error)]
pub enum PortError {
    #[error(transparent)]
    Open(#[from] OpenError),
    #[error("cannot create the {port} port on instance '{instance}': {detail}")]
    Create {
        port: &'static str,
        instance: String,
        detail: String,
    },
}

fn create_err(port: &'static str, instance: &str, e: impl core::fmt::Debug) -> PortError {
    PortError::Create {
        port,
        instance: instance.to_string(),
        detail: format!("{e:?}"),
    }
}

impl SimPorts {
    pub fn open(instance: &str) -> Result<Self, PortError> {
        let node = ipc::node("ndap-sim")?;
        let state = ipc::state_service(&node, instance)?;
        let command = ipc::command_service(&node, instance)?;
        let sim = ipc::sim_service(&node, instance)?;
        let state_event = ipc::state_event_service(&node, instance)?;
        let command_event = ipc::command_event_service(&node, instance)?;
        Ok(Self {
            state_pub: state.publisher_builder().create().map_err(|e| {
                create_err(
                    "state publisher (is another simulator or robot driver running?)",
                    instance,
                    e,
                )
            })?,
            commands: NewestReader::new(
                command
                    .subscriber_builder()
                    .buffer_size(1)
                    .create()
                    .map_err(|e| create_err("command subscriber", instance, e))?,
            ),
            sim_server: sim.server_builder().create().map_err(|e| {
                create_err("sim server (is another simulator running?)", instance, e)
            })?,
            state_event: state_event
                .notifier_builder()
                .create()
                .map_err(|e| create_err("state-event notifier", instance, e))?,
            command_event: command_event
                .listener_builder()
                .create()
                .map_err(|e| create_err("command-event listener", instance, e))?,
            _node: node,
        })
    }

    /// Publishes a state and wakes state-triggered daemons.
    pub fn publish(&self, state: &RobotState) {
        // A full or absent subscriber is not an error for a state stream.
        let _ = self.state_pub.send_copy(*state);
        let _ = self.state_event.notify();
    }

    /// The newest command since the last call, if any (older ones are
    /// superseded: a servo follows the latest set-point).
    pub fn latest_command(&mut self) -> Option<Newest<JointCommand>> {
        self.commands.take()
    }

    /// Waits up to `timeout` for the daemon's "command published" event.
    pub fn wait_for_command_event(&self, timeout: core::time::Duration) {
        let _ = self.command_event.timed_wait(|_| {}, timeout);
    }

    /// Answers pending sim requests with `handle`.
    pub fn serve(&self, mut handle: impl FnMut(&SimRequest) -> SimResponse) {
        while let Ok(Some(request)) = self.sim_server.receive() {
            let response = handle(request.payload());
            let _ = request.send_copy(response);
        }
    }
}
