//! Raw bindings to `cpp/ruckig_shim.h` (compiled by `build.rs`).
//!
//! Only [`super`] calls these; everything here mirrors the C header exactly.
//! All array pointers point to exactly N doubles, where N is the DoF count in
//! the function's name.

use std::marker::{PhantomData, PhantomPinned};

pub const WORKING: i32 = 0;
pub const FINISHED: i32 = 1;
pub const ERROR: i32 = -1;
pub const ERROR_INVALID_INPUT: i32 = -100;
pub const ERROR_TRAJECTORY_DURATION: i32 = -101;
pub const ERROR_POSITIONAL_LIMITS: i32 = -102;
pub const ERROR_ZERO_LIMITS: i32 = -104;
pub const ERROR_EXECUTION_TIME_CALCULATION: i32 = -110;
pub const ERROR_SYNCHRONIZATION_CALCULATION: i32 = -111;
pub const EXCEPTION: i32 = -1000;

/// `NdapRuckigInfo`.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default)]
pub struct Info {
    pub trajectory_duration: f64,
    pub time: f64,
    pub new_calculation: i32,
}

/// Opaque `NdapRuckig7` / `NdapRuckig2`. One Rust type serves both: the
/// pairing of a handle with the functions of the same DoF count is enforced by
/// [`Ops`] tables, which the safe layer selects by its const generic. The
/// markers make it `!Send`, `!Sync` and `!Unpin`, as the Rustonomicon advises
/// for opaque FFI types.
#[repr(C)]
pub struct Handle {
    _data: [u8; 0],
    _marker: PhantomData<(*mut u8, PhantomPinned)>,
}

pub type CreateFn = unsafe extern "C" fn(delta_time: f64) -> *mut Handle;
pub type DestroyFn = unsafe extern "C" fn(handle: *mut Handle);
pub type ResetFn = unsafe extern "C" fn(handle: *mut Handle);
pub type UpdateFn = unsafe extern "C" fn(
    handle: *mut Handle,
    current_position: *const f64,
    current_velocity: *const f64,
    current_acceleration: *const f64,
    target_position: *const f64,
    target_velocity: *const f64,
    target_acceleration: *const f64,
    max_velocity: *const f64,
    max_acceleration: *const f64,
    max_jerk: *const f64,
    min_velocity: *const f64,
    min_acceleration: *const f64,
    new_position: *mut f64,
    new_velocity: *mut f64,
    new_acceleration: *mut f64,
    info: *mut Info,
) -> i32;
pub type BrakeFn = unsafe extern "C" fn(
    handle: *mut Handle,
    current_position: *const f64,
    current_velocity: *const f64,
    current_acceleration: *const f64,
    max_acceleration: *const f64,
    max_jerk: *const f64,
    min_acceleration: *const f64,
    new_position: *mut f64,
    new_velocity: *mut f64,
    new_acceleration: *mut f64,
    info: *mut Info,
) -> i32;

/// The five entry points for one DoF count.
pub struct Ops {
    pub create: CreateFn,
    pub destroy: DestroyFn,
    pub reset: ResetFn,
    pub update: UpdateFn,
    pub brake: BrakeFn,
}

// The C functions take `NdapRuckig7*` / `NdapRuckig2*`; declaring them with
// `*mut Handle` is ABI-identical (all are plain data pointers).
unsafe extern "C" {
    fn ndap_ruckig7_create(delta_time: f64) -> *mut Handle;
    fn ndap_ruckig7_destroy(handle: *mut Handle);
    fn ndap_ruckig7_reset(handle: *mut Handle);
    fn ndap_ruckig7_update(
        handle: *mut Handle,
        current_position: *const f64,
        current_velocity: *const f64,
        current_acceleration: *const f64,
        target_position: *const f64,
        target_velocity: *const f64,
        target_acceleration: *const f64,
        max_velocity: *const f64,
        max_acceleration: *const f64,
        max_jerk: *const f64,
        min_velocity: *const f64,
        min_acceleration: *const f64,
        new_position: *mut f64,
        new_velocity: *mut f64,
        new_acceleration: *mut f64,
        info: *mut Info,
    ) -> i32;
    fn ndap_ruckig7_brake(
        handle: *mut Handle,
        current_position: *const f64,
        current_velocity: *const f64,
        current_acceleration: *const f64,
        max_acceleration: *const f64,
        max_jerk: *const f64,
        min_acceleration: *const f64,
        new_position: *mut f64,
        new_velocity: *mut f64,
        new_acceleration: *mut f64,
        info: *mut Info,
    ) -> i32;

    fn ndap_ruckig2_create(delta_time: f64) -> *mut Handle;
    fn ndap_ruckig2_destroy(handle: *mut Handle);
    fn ndap_ruckig2_reset(handle: *mut Handle);
    fn ndap_ruckig2_update(
        handle: *mut Handle,
        current_position: *const f64,
        current_velocity: *const f64,
        current_acceleration: *const f64,
        target_position: *const f64,
        target_velocity: *const f64,
        target_acceleration: *const f64,
        max_velocity: *const f64,
        max_acceleration: *const f64,
        max_jerk: *const f64,
        min_velocity: *const f64,
        min_acceleration: *const f64,
        new_position: *mut f64,
        new_velocity: *mut f64,
        new_acceleration: *mut f64,
        info: *mut Info,
    ) -> i32;
    fn ndap_ruckig2_brake(
        handle: *mut Handle,
        current_position: *const f64,
        current_velocity: *const f64,
        current_acceleration: *const f64,
        max_acceleration: *const f64,
        max_jerk: *const f64,
        min_acceleration: *const f64,
        new_position: *mut f64,
        new_velocity: *mut f64,
        new_acceleration: *mut f64,
        info: *mut Info,
    ) -> i32;
}

pub const OPS7: Ops = Ops {
    create: ndap_ruckig7_create,
    destroy: ndap_ruckig7_destroy,
    reset: ndap_ruckig7_reset,
    update: ndap_ruckig7_update,
    brake: ndap_ruckig7_brake,
};

pub const OPS2: Ops = Ops {
    create: ndap_ruckig2_create,
    destroy: ndap_ruckig2_destroy,
    reset: ndap_ruckig2_reset,
    update: ndap_ruckig2_update,
    brake: ndap_ruckig2_brake,
};
