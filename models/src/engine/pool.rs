//! Data parallelism: a pool of worker threads spawned once, each with its
//! own workspace (for the U-Net a [`Workspace`] with its GEMM scratch) and
//! gradient vector, and one slice of every batch, for any
//! [`ShardedLoss`]. The calling thread is worker 0, so `threads = 1` spawns
//! nothing.
//!
//! A step hands every worker its rows of the shared batch, runs worker 0's
//! share on the caller, waits, and sums the gradients in worker order
//! (fixed, so a seed and a thread count give the same weights bit for
//! bit). Synchronisation is a mutex + two condvars; neither they nor the
//! read/write locks allocate, so a step allocates nothing.

use std::sync::{Arc, Condvar, Mutex, RwLock};
use std::thread::JoinHandle;

use super::EngineError;
use super::loss::mse_grad;
use super::net::{Net, Workspace};
use crate::kernels::Isa;

/// One batch's network inputs and regression target, `capacity` rows.
#[derive(Debug, Clone)]
pub struct BatchBuf {
    pub len: usize,
    pub sample: Vec<f32>,
    pub timestep: Vec<f32>,
    pub cond: Vec<f32>,
    pub target: Vec<f32>,
}

impl BatchBuf {
    pub fn new(net: &Net, capacity: usize) -> Self {
        let n = capacity * net.sample_len();
        Self {
            len: 0,
            sample: vec![0.0; n],
            timestep: vec![0.0; capacity],
            cond: vec![0.0; capacity * net.config().global_cond_dim],
            target: vec![0.0; n],
        }
    }

    pub fn capacity(&self) -> usize {
        self.timestep.len()
    }
}

/// A loss whose forward and backward over a batch split by rows: the
/// U-Net's ε-MSE ([`Net`]) and the dynamics model's rollout loss
/// (`models/src/dynamics/engine.rs`). Each worker runs its rows into its own
/// workspace and gradient; the pool sums them.
pub trait ShardedLoss: Send + Sync + 'static {
    /// One worker's buffers, for up to `rows` rows.
    type Workspace: Send + 'static;
    /// A batch, filled between steps.
    type Batch: Send + Sync + 'static;
    /// Length of the flat parameter (and gradient) vector.
    fn params_len(&self) -> usize;
    fn workspace(&self, rows: usize, isa: Isa) -> Result<Self::Workspace, EngineError>;
    fn batch(&self, capacity: usize) -> Self::Batch;
    /// Rows filled in `batch`.
    fn rows(batch: &Self::Batch) -> usize;
    /// Forward and backward of `rows` of `batch`: writes the gradient of
    /// the *whole batch's* loss with respect to `params` restricted to
    /// these rows into `grads` (overwritten, so the workers' sum is the
    /// batch gradient), and returns these rows' share of the loss sum.
    fn run(
        &self,
        ws: &mut Self::Workspace,
        params: &[f32],
        batch: &Self::Batch,
        rows: std::ops::Range<usize>,
        grads: &mut [f32],
    ) -> f64;
    /// The batch's loss from the workers' summed shares.
    fn loss(&self, sum: f64, batch: &Self::Batch) -> f32;
}

impl ShardedLoss for Net {
    type Workspace = Workspace;
    type Batch = BatchBuf;

    fn params_len(&self) -> usize {
        self.layout().total
    }

    fn workspace(&self, rows: usize, isa: Isa) -> Result<Workspace, EngineError> {
        Workspace::new(self, rows, isa)
    }

    fn batch(&self, capacity: usize) -> BatchBuf {
        BatchBuf::new(self, capacity)
    }

    fn rows(batch: &BatchBuf) -> usize {
        batch.len
    }

    fn run(
        &self,
        ws: &mut Workspace,
        params: &[f32],
        batch: &BatchBuf,
        rows: std::ops::Range<usize>,
        grads: &mut [f32],
    ) -> f64 {
        grads.fill(0.0);
        if rows.is_empty() {
            return 0.0;
        }
        let (s, g) = (self.sample_len(), self.config().global_cond_dim);
        let n_total = batch.len * s;
        self.forward(
            ws,
            params,
            &batch.sample[rows.start * s..rows.end * s],
            &batch.timestep[rows.clone()],
            &batch.cond[rows.start * g..rows.end * g],
        )
        .expect("shapes checked when the pool was built");
        let (pred, dpred) = ws.output_and_grad(self);
        let sse = mse_grad(
            pred,
            &batch.target[rows.start * s..rows.end * s],
            n_total,
            dpred,
        );
        self.backward(ws, params, grads)
            .expect("shapes checked when the pool was built");
        sse
    }

    /// The mean squared error per output value.
    fn loss(&self, sse: f64, batch: &BatchBuf) -> f32 {
        (sse / (batch.len * self.sample_len()) as f64) as f32
    }
}

/// One worker's share: its workspace and what it produced.
struct Worker<L: ShardedLoss> {
    ws: L::Workspace,
    grads: Vec<f32>,
    loss: f64,
}

impl<L: ShardedLoss> Worker<L> {
    fn run(&mut self, job: &L, params: &[f32], batch: &L::Batch, rows: std::ops::Range<usize>) {
        self.loss = job.run(&mut self.ws, params, batch, rows, &mut self.grads);
    }
}

#[derive(Default)]
struct Control {
    generation: u64,
    finished: usize,
    quit: bool,
}

struct Shared<L: ShardedLoss> {
    job: Arc<L>,
    params: RwLock<Vec<f32>>,
    batch: RwLock<L::Batch>,
    control: Mutex<Control>,
    start: Condvar,
    done: Condvar,
    /// Workers 1.. (worker 0 lives in the pool itself).
    workers: Vec<Mutex<Worker<L>>>,
    threads: usize,
}

impl<L: ShardedLoss> Shared<L> {
    fn rows(&self, w: usize, len: usize) -> std::ops::Range<usize> {
        w * len / self.threads..(w + 1) * len / self.threads
    }
}

/// The worker threads and the state they share.
pub struct Pool<L: ShardedLoss = Net> {
    shared: Arc<Shared<L>>,
    main: Worker<L>,
    handles: Vec<JoinHandle<()>>,
    /// The summed gradient of the last step.
    grads: Vec<f32>,
}

impl<L: ShardedLoss> Pool<L> {
    /// Spawns `threads − 1` workers, each with a workspace for its share of
    /// a `batch_size` batch.
    pub fn new(
        job: Arc<L>,
        params: Vec<f32>,
        batch_size: usize,
        threads: usize,
        isa: Isa,
    ) -> Result<Self, EngineError> {
        if threads == 0 {
            return Err(EngineError::shape("threads", "must be at least 1".into()));
        }
        if params.len() != job.params_len() {
            return Err(EngineError::shape(
                "params",
                format!(
                    "{} values, the network has {}",
                    params.len(),
                    job.params_len()
                ),
            ));
        }
        let share = batch_size.div_ceil(threads);
        let worker = || -> Result<Worker<L>, EngineError> {
            Ok(Worker {
                ws: job.workspace(share, isa)?,
                grads: vec![0.0; params.len()],
                loss: 0.0,
            })
        };
        let main = worker()?;
        let workers = (1..threads)
            .map(|_| worker().map(Mutex::new))
            .collect::<Result<Vec<_>, _>>()?;
        let n = params.len();
        let shared = Arc::new(Shared {
            batch: RwLock::new(job.batch(batch_size)),
            job,
            params: RwLock::new(params),
            control: Mutex::new(Control::default()),
            start: Condvar::new(),
            done: Condvar::new(),
            workers,
            threads,
        });
        let handles = (1..threads)
            .map(|w| {
                let s = Arc::clone(&shared);
                std::thread::Builder::new()
                    .name(format!("engine-{w}"))
                    .spawn(move || worker_loop(&s, w))
                    .expect("spawn engine worker")
            })
            .collect();
        Ok(Self {
            shared,
            main,
            handles,
            grads: vec![0.0; n],
        })
    }

    pub fn threads(&self) -> usize {
        self.shared.threads
    }

    /// The loss the workers compute.
    pub fn job(&self) -> &L {
        &self.shared.job
    }

    /// Fills the shared batch (between steps, so no worker reads it).
    pub fn with_batch<R>(&mut self, f: impl FnOnce(&mut L::Batch) -> R) -> R {
        f(&mut self.shared.batch.write().expect("batch lock"))
    }

    /// The weights (between steps).
    pub fn params(&self) -> std::sync::RwLockReadGuard<'_, Vec<f32>> {
        self.shared.params.read().expect("params lock")
    }

    /// Updates the weights (between steps).
    pub fn params_mut(&mut self) -> std::sync::RwLockWriteGuard<'_, Vec<f32>> {
        self.shared.params.write().expect("params lock")
    }

    /// Forward + backward of the current batch over all workers; returns
    /// the batch's loss ([`ShardedLoss::loss`]), and the summed gradient in
    /// [`Pool::grads`].
    pub fn compute(&mut self) -> f32 {
        let s = &*self.shared;
        {
            let mut c = s.control.lock().expect("control lock");
            c.generation += 1;
            c.finished = 0;
        }
        s.start.notify_all();
        {
            let params = s.params.read().expect("params lock");
            let batch = s.batch.read().expect("batch lock");
            let len = L::rows(&batch);
            self.main.run(&s.job, &params, &batch, s.rows(0, len));
        }
        let mut c = s.control.lock().expect("control lock");
        while c.finished < s.threads - 1 {
            c = s.done.wait(c).expect("control lock");
        }
        drop(c);
        self.grads.copy_from_slice(&self.main.grads);
        let mut sum = self.main.loss;
        for w in &s.workers {
            let w = w.lock().expect("worker lock");
            for (a, &b) in self.grads.iter_mut().zip(&w.grads) {
                *a += b;
            }
            sum += w.loss;
        }
        s.job.loss(sum, &s.batch.read().expect("batch lock"))
    }

    /// The summed gradient of the last [`Pool::compute`].
    pub fn grads(&self) -> &[f32] {
        &self.grads
    }

    /// The weights and the gradient together (for the optimizer step).
    pub fn params_and_grads(&mut self) -> (std::sync::RwLockWriteGuard<'_, Vec<f32>>, &[f32]) {
        (
            self.shared.params.write().expect("params lock"),
            &self.grads,
        )
    }
}

fn worker_loop<L: ShardedLoss>(s: &Shared<L>, w: usize) {
    let mut seen = 0u64;
    loop {
        {
            let mut c = s.control.lock().expect("control lock");
            while c.generation == seen && !c.quit {
                c = s.start.wait(c).expect("control lock");
            }
            if c.quit {
                return;
            }
            seen = c.generation;
        }
        {
            let params = s.params.read().expect("params lock");
            let batch = s.batch.read().expect("batch lock");
            let mut worker = s.workers[w - 1].lock().expect("worker lock");
            worker.run(&s.job, &params, &batch, s.rows(w, L::rows(&batch)));
        }
        let mut c = s.control.lock().expect("control lock");
        c.finished += 1;
        drop(c);
        s.done.notify_all();
    }
}

impl<L: ShardedLoss> Drop for Pool<L> {
    fn drop(&mut self) {
        self.shared.control.lock().expect("control lock").quit = true;
        self.shared.start.notify_all();
        for h in self.handles.drain(..) {
            let _ = h.join();
        }
    }
}
