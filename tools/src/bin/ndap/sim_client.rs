//! A client for the simulator's request-response service
//! (`ndap/<instance>/sim`): seeded resets, episode queries, arm recovery.

use anyhow::{Context, Result, bail};
use iceoryx2::port::client::Client;
use iceoryx2::prelude::*;
use ndap_rt::ipc::{self, Ipc};
use ndap_rt::wire::{SimRequest, SimResponse, control_result, sim_op};
use std::time::{Duration, Instant};

pub struct SimClient {
    client: Client<Ipc, SimRequest, (), SimResponse, ()>,
    _node: Node<Ipc>,
    next_seq: u64,
}

impl SimClient {
    pub fn connect(instance: &str) -> Result<Self> {
        let node = ipc::node("ndap-live").context("cannot create an iceoryx2 node")?;
        let service = ipc::sim_service(&node, instance)?;
        let client = service
            .client_builder()
            .create()
            .map_err(|e| anyhow::anyhow!("cannot create a sim client: {e:?}"))?;
        Ok(Self {
            client,
            _node: node,
            next_seq: 1,
        })
    }

    /// Sends `request` and waits up to `timeout` for its answer; a refused
    /// request is an error carrying the simulator's message.
    pub fn call(&mut self, mut request: SimRequest, timeout: Duration) -> Result<SimResponse> {
        request.seq = self.next_seq;
        self.next_seq += 1;
        let pending = self
            .client
            .send_copy(request)
            .map_err(|e| anyhow::anyhow!("cannot send a sim request: {e:?}"))?;
        let started = Instant::now();
        while started.elapsed() < timeout {
            if let Ok(Some(r)) = pending.receive() {
                let r = *r.payload();
                if r.result != control_result::OK {
                    bail!(
                        "the simulator refused op {}: {}",
                        request.op,
                        r.message.as_str()
                    );
                }
                return Ok(r);
            }
            std::thread::sleep(Duration::from_micros(200));
        }
        bail!(
            "the simulator did not answer op {} within {} ms",
            request.op,
            timeout.as_millis()
        )
    }

    pub fn query(&mut self, timeout: Duration) -> Result<SimResponse> {
        self.call(SimRequest::new(sim_op::QUERY), timeout)
    }

    /// A new episode from the task's reset distribution with `seed`.
    pub fn reset_seeded(&mut self, seed: u64, timeout: Duration) -> Result<SimResponse> {
        let mut r = SimRequest::new(sim_op::RESET);
        r.seed = seed;
        self.call(r, timeout)
    }

    /// Clears a reflex or communication stop of the emulated arm.
    pub fn recover(&mut self, timeout: Duration) -> Result<SimResponse> {
        self.call(SimRequest::new(sim_op::RECOVER), timeout)
    }
}
