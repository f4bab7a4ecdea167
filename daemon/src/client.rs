//! A client for ndapd's control service (used by ndapctl and the `ndap` tool).

use iceoryx2::prelude::*;
use ndap_rt::ipc::{self, Ipc};
use ndap_rt::rpc::{self, Rpc, RpcError};
use ndap_rt::wire::{self, CONTROL_ABI_VERSION, ControlRequest, ControlResponse};
use std::time::Duration;

#[derive(Debug, thiserror::Error)]
pub enum ClientError {
    #[error("no ndapd instance '{0}' running")]
    NoDaemon(String),
    #[error("ndapd '{instance}' did not answer within {ms} ms")]
    Timeout { instance: String, ms: u128 },
    #[error("--instance {0:?}: not a valid instance name")]
    BadInstance(String),
    #[error(
        "ndapd '{instance}' speaks control version {got}, this client {CONTROL_ABI_VERSION}: use the ndapctl of the same ndap build"
    )]
    Version { instance: String, got: u32 },
    #[error("iceoryx2: {0}")]
    Ipc(String),
}

pub struct ControlClient {
    instance: String,
    rpc: Rpc<ControlRequest, ControlResponse>,
    _node: Node<Ipc>,
}

impl ControlClient {
    /// Connects to a running daemon; fails fast if none serves the instance.
    pub fn connect(instance: &str) -> Result<Self, ClientError> {
        // Quiet iceoryx2's notice about running on its built-in defaults.
        set_log_level(LogLevel::Error);
        let name = wire::service::name(instance, wire::service::CONTROL);
        let service_name =
            ServiceName::new(&name).map_err(|_| ClientError::BadInstance(instance.into()))?;
        match Ipc::does_exist(
            &service_name,
            Config::global_config(),
            MessagingPattern::RequestResponse,
        ) {
            Ok(true) => {}
            _ => return Err(ClientError::NoDaemon(instance.into())),
        }
        let node = ipc::node("ndapctl").map_err(|e| ClientError::Ipc(e.to_string()))?;
        // Message types that differ from this build's (iceoryx2 compares
        // their names, sizes and alignments) mean an ndapd of another
        // control version; any other failure, one that went away meanwhile.
        let rpc = rpc::control(&node, instance).map_err(|e| match e {
            RpcError::Open(e) if e.detail.contains("IncompatibleRequestOrResponseType") => {
                ClientError::Ipc(format!(
                    "ndap/{instance}/control carries other message types than this build's (control version {CONTROL_ABI_VERSION}): use the ndapctl of the running ndapd's build"
                ))
            }
            RpcError::Open(_) => ClientError::NoDaemon(instance.into()),
            other => ClientError::Ipc(other.to_string()),
        })?;
        Ok(Self {
            instance: instance.into(),
            rpc,
            _node: node,
        })
    }

    /// Sends `request` (numbered by the client) and waits up to `timeout`
    /// for its answer (`ndap_rt::rpc::Rpc::call`).
    pub fn call(
        &mut self,
        request: &ControlRequest,
        timeout: Duration,
    ) -> Result<ControlResponse, ClientError> {
        let response = self.rpc.call(*request, timeout).map_err(|e| match e {
            RpcError::NoServer { .. } => ClientError::NoDaemon(self.instance.clone()),
            RpcError::NoReply { .. } => ClientError::Timeout {
                instance: self.instance.clone(),
                ms: timeout.as_millis(),
            },
            other => ClientError::Ipc(other.to_string()),
        })?;
        if response.abi_version != CONTROL_ABI_VERSION {
            return Err(ClientError::Version {
                instance: self.instance.clone(),
                got: response.abi_version,
            });
        }
        Ok(response)
    }
}
