//! Request-response clients of ndap's services: each request numbered, the
//! reply that echoes its number awaited with a bound. [`SimClient`] speaks
//! to the simulator's `ndap/<instance>/sim` service (the `ndap` tool's
//! demo and soak, the end-to-end tests); [`Rpc`] is the numbered call for
//! any of the request-response services (the tests load the daemon's
//! control service with it; ndapctl's `ControlClient` wraps it and also
//! checks the control version).
//!
//! Not for the real-time path: a call sleeps while it waits.

use crate::ipc::{self, Ipc, OpenError};
use crate::wire::{
    self, ControlRequest, ControlResponse, SimRequest, SimResponse, control_result, sim_op,
};
use core::fmt::Debug;
use iceoryx2::port::client::Client;
use iceoryx2::prelude::*;
use iceoryx2::service::port_factory::request_response;
use std::time::{Duration, Instant};

/// Request-response messages carry a `seq` the reply echoes.
pub trait Numbered: Copy + Debug + ZeroCopySend {
    fn seq(&self) -> u64;
    fn set_seq(&mut self, seq: u64);
}

macro_rules! numbered {
    ($($t:ty),*) => {$(
        impl Numbered for $t {
            fn seq(&self) -> u64 {
                self.seq
            }
            fn set_seq(&mut self, seq: u64) {
                self.seq = seq;
            }
        }
    )*};
}

numbered!(SimRequest, SimResponse, ControlRequest, ControlResponse);

/// Why a call got no usable answer.
#[derive(Debug, thiserror::Error)]
pub enum RpcError {
    #[error(transparent)]
    Open(#[from] OpenError),
    #[error("{service}: cannot create a client: {detail}")]
    Client { service: String, detail: String },
    #[error("{service}: cannot send: {detail}")]
    Send { service: String, detail: String },
    #[error("{service}: receive: {detail}")]
    Receive { service: String, detail: String },
    #[error("{service}: no reply to {request} within {timeout:?}")]
    NoReply {
        service: String,
        request: String,
        timeout: Duration,
    },
    #[error("{service}: no server answered within {timeout:?}")]
    NoServer { service: String, timeout: Duration },
    /// The simulator answered, with another result than OK.
    #[error("the simulator refused op {op}: {message}")]
    Refused { op: u32, message: String },
}

/// A request-response client that numbers its requests and waits, bounded,
/// for the matching reply. It retries while no server is connected yet, so
/// it can be used right after starting the server's process.
pub struct Rpc<Req: Numbered, Resp: Numbered> {
    client: Client<Ipc, Req, (), Resp, ()>,
    service: String,
    next_seq: u64,
}

impl<Req: Numbered, Resp: Numbered> Rpc<Req, Resp> {
    fn new(client: Client<Ipc, Req, (), Resp, ()>, service: String) -> Self {
        Self {
            client,
            service,
            next_seq: 1,
        }
    }

    /// Sends `request` (with the next seq) and returns the reply, whatever
    /// its result code, or an error when nothing answered within `timeout`.
    pub fn call(&mut self, mut request: Req, timeout: Duration) -> Result<Resp, RpcError> {
        let deadline = Instant::now() + timeout;
        loop {
            let seq = self.next_seq;
            self.next_seq += 1;
            request.set_seq(seq);
            let pending = self.client.send_copy(request).map_err(|e| RpcError::Send {
                service: self.service.clone(),
                detail: format!("{e:?}"),
            })?;
            if pending.number_of_server_connections() > 0 {
                loop {
                    match pending.receive() {
                        Ok(Some(reply)) if reply.payload().seq() == seq => {
                            return Ok(*reply.payload());
                        }
                        Ok(_) => {}
                        Err(e) => {
                            return Err(RpcError::Receive {
                                service: self.service.clone(),
                                detail: format!("{e:?}"),
                            });
                        }
                    }
                    if Instant::now() >= deadline {
                        return Err(RpcError::NoReply {
                            service: self.service.clone(),
                            request: format!("{request:?}"),
                            timeout,
                        });
                    }
                    if !pending.is_connected() {
                        break; // the server went away; try again
                    }
                    std::thread::sleep(Duration::from_micros(200));
                }
            }
            if Instant::now() >= deadline {
                return Err(RpcError::NoServer {
                    service: self.service.clone(),
                    timeout,
                });
            }
            std::thread::sleep(Duration::from_millis(5));
        }
    }
}

/// A numbered client of `service` (`ndap/<instance>/<leaf>`).
fn client_of<Req: Numbered, Resp: Numbered>(
    service: &request_response::PortFactory<Ipc, Req, (), Resp, ()>,
    instance: &str,
    leaf: &str,
) -> Result<Rpc<Req, Resp>, RpcError> {
    let service_name = wire::service::name(instance, leaf);
    let client = service
        .client_builder()
        .create()
        .map_err(|e| RpcError::Client {
            service: service_name.clone(),
            detail: format!("{e:?}"),
        })?;
    Ok(Rpc::new(client, service_name))
}

/// A numbered client of the daemon's `ndap/<instance>/control` service, on
/// `node`.
pub fn control(
    node: &Node<Ipc>,
    instance: &str,
) -> Result<Rpc<ControlRequest, ControlResponse>, RpcError> {
    let service = ipc::control_service(node, instance)?;
    client_of(&service, instance, wire::service::CONTROL)
}

/// The simulator's request-response service, one method per operation;
/// each answer other than OK is [`RpcError::Refused`].
pub struct SimClient {
    rpc: Rpc<SimRequest, SimResponse>,
    /// The client's own node, when it was not opened on the caller's.
    _node: Option<Node<Ipc>>,
}

impl SimClient {
    /// A client on its own iceoryx2 node, named `role`.
    pub fn connect(role: &str, instance: &str) -> Result<Self, RpcError> {
        let node = ipc::node(role)?;
        let mut client = Self::open(&node, instance)?;
        client._node = Some(node);
        Ok(client)
    }

    /// A client on the caller's `node`.
    pub fn open(node: &Node<Ipc>, instance: &str) -> Result<Self, RpcError> {
        let service = ipc::sim_service(node, instance)?;
        Ok(Self {
            rpc: client_of(&service, instance, wire::service::SIM)?,
            _node: None,
        })
    }

    /// Sends `request` and returns the answer, whatever its result code.
    pub fn call(
        &mut self,
        request: SimRequest,
        timeout: Duration,
    ) -> Result<SimResponse, RpcError> {
        self.rpc.call(request, timeout)
    }

    /// Sends `request`; an answer other than OK is [`RpcError::Refused`]
    /// with the simulator's message.
    pub fn call_ok(
        &mut self,
        request: SimRequest,
        timeout: Duration,
    ) -> Result<SimResponse, RpcError> {
        let r = self.call(request, timeout)?;
        if r.result != control_result::OK {
            return Err(RpcError::Refused {
                op: request.op,
                message: r.message.as_str().to_string(),
            });
        }
        Ok(r)
    }

    /// The current episode and arm (QUERY).
    pub fn query(&mut self, timeout: Duration) -> Result<SimResponse, RpcError> {
        self.call_ok(SimRequest::new(sim_op::QUERY), timeout)
    }

    /// A new episode from the task's reset distribution with `seed`.
    pub fn reset_seeded(&mut self, seed: u64, timeout: Duration) -> Result<SimResponse, RpcError> {
        let mut r = SimRequest::new(sim_op::RESET);
        r.seed = seed;
        self.call_ok(r, timeout)
    }

    /// A new episode with the block at `pose` (x m, y m, θ rad) and the
    /// pusher at `pusher_xy`.
    pub fn reset_to(
        &mut self,
        pose: [f64; 3],
        pusher_xy: [f64; 2],
        timeout: Duration,
    ) -> Result<SimResponse, RpcError> {
        let mut r = SimRequest::new(sim_op::RESET);
        r.use_pose = 1;
        r.pose = pose;
        r.pusher_xy = pusher_xy;
        self.call_ok(r, timeout)
    }

    /// Clears a reflex or communication stop of the emulated arm.
    pub fn recover(&mut self, timeout: Duration) -> Result<SimResponse, RpcError> {
        self.call_ok(SimRequest::new(sim_op::RECOVER), timeout)
    }

    /// Arms a [`wire::sim_fault`] kind with its count (or µs for DELAY).
    pub fn inject_fault(
        &mut self,
        kind: u32,
        count: u64,
        timeout: Duration,
    ) -> Result<SimResponse, RpcError> {
        let mut r = SimRequest::new(sim_op::INJECT_FAULT);
        r.fault = kind;
        r.fault_count = count;
        self.call_ok(r, timeout)
    }
}
