//! Allocation-free inference kernels. Every kernel writes into buffers its
//! caller owns; nothing here allocates after construction, so the planner
//! thread can run a network per 10 Hz tick without touching the heap.

pub mod gemm;
