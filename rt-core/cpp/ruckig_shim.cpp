// ndap's allocation-free C ABI over ruckig's fixed-DoF core. See ruckig_shim.h
// for the contract; this file explains the design choices.
//
// Design: "stateless per call". The caller passes the full current state,
// target and limits on every cycle, and gets the next state back in its own
// arrays. We chose this over a stateful API (where the shim would keep the
// state and apply OutputParameter::pass_to_input itself) because:
//  - The servo loop owns the truth about the arm's state. After a reflex stop,
//    a fault, a mode switch or a re-sync to measured joints it must be able to
//    say "you are *here*", and a stateful API needs a separate, easy to forget
//    "set state" call for that.
//  - Replay: a recorded episode carries exactly these per-cycle inputs, so
//    feeding them back reproduces the commands without hidden shim state.
//  - It costs nothing. ruckig::Ruckig::update() keeps a copy of the last input
//    and only recalculates when the new input differs; after update it applies
//    pass_to_input to that copy. So when the caller feeds back the previous
//    outputs (the normal case), the input compares equal and ruckig just
//    samples the cached trajectory, exactly as if we had called pass_to_input.
//    The one thing we do not use is OutputParameter::pass_to_input on the
//    caller's behalf; for fixed DoFs it is only std::array copies (it erases
//    waypoints only when there are some, and we never use waypoints), so it
//    would not allocate either, but the caller does that copy for free.
//  Consequence for bit-exact replay: the output depends on the input *and* on
//  whether ruckig's cache hit, so replay must start from the episode's first
//  cycle (or from a reset) to reproduce commands bit for bit.
//
// Allocation: Ruckig<N>, InputParameter<N> and OutputParameter<N> hold only
// std::array data (plus std::vector/std::optional members for waypoints and
// per-section limits that stay empty, and copying an empty vector does not
// allocate). They live in a handle allocated once by *_create. We never define
// WITH_CLOUD_CLIENT, which would switch the trajectory containers to
// std::vector and route waypoints to an HTTP client.
//
// Exceptions: Ruckig<N> is instantiated with throw_error = false, so
// validation failures come back as Result codes rather than exceptions, but we
// still wrap every entry point in try/catch(...): unwinding into Rust through
// an extern "C" frame is undefined behaviour, and the cost of a try block on
// the non-throwing path is zero with table-based unwinding.

#include "ruckig_shim.h"

#include <cmath>
#include <cstddef>
#include <limits>
#include <new>

#include <ruckig/ruckig.hpp>

namespace {

template <std::size_t N>
struct Handle {
    ruckig::Ruckig<N> otg;
    ruckig::InputParameter<N> input;
    ruckig::OutputParameter<N> output;

    explicit Handle(double delta_time) : otg(delta_time) {}
};

template <std::size_t N>
inline void copy_in(std::array<double, N>& dst, const double* src) {
    for (std::size_t i = 0; i < N; ++i) {
        dst[i] = src[i];
    }
}

template <std::size_t N>
inline void copy_out(double* dst, const std::array<double, N>& src) {
    for (std::size_t i = 0; i < N; ++i) {
        dst[i] = src[i];
    }
}

// T is NdapRuckig7 or NdapRuckig2 (defined below as Handle<N>).
template <class T>
T* create(double delta_time) noexcept {
    // Reject a bad cycle time here: ruckig would only notice at the first
    // update (as ErrorInvalidInput), far from the configuration mistake.
    if (!std::isfinite(delta_time) || !(delta_time > 0.0)) {
        return nullptr;
    }
    try {
        return new (std::nothrow) T(delta_time);
    } catch (...) {
        return nullptr;
    }
}

// Runs ruckig on the prepared input and publishes the result. Outputs are
// copied only on success, so a failed cycle never leaks stale or NaN values
// into the caller's command arrays.
template <std::size_t N>
int32_t step(Handle<N>& h, double* new_position, double* new_velocity, double* new_acceleration,
             NdapRuckigInfo* info) {
    const ruckig::Result result = h.otg.update(h.input, h.output);
    if (result != ruckig::Result::Working && result != ruckig::Result::Finished) {
        return static_cast<int32_t>(result);
    }
    copy_out(new_position, h.output.new_position);
    copy_out(new_velocity, h.output.new_velocity);
    copy_out(new_acceleration, h.output.new_acceleration);
    if (info != nullptr) {
        info->trajectory_duration = h.output.trajectory.get_duration();
        info->time = h.output.time;
        info->new_calculation = h.output.new_calculation ? 1 : 0;
    }
    return static_cast<int32_t>(result);
}

template <std::size_t N>
int32_t update(Handle<N>* h, const double* cp, const double* cv, const double* ca, const double* tp,
               const double* tv, const double* ta, const double* max_v, const double* max_a,
               const double* max_j, const double* min_v, const double* min_a, double* np,
               double* nv, double* na, NdapRuckigInfo* info) noexcept {
    if (h == nullptr || cp == nullptr || cv == nullptr || ca == nullptr || tp == nullptr ||
        tv == nullptr || ta == nullptr || max_v == nullptr || max_a == nullptr ||
        max_j == nullptr || np == nullptr || nv == nullptr || na == nullptr) {
        return NDAP_RUCKIG_NULL_ARGUMENT;
    }
    try {
        auto& in = h->input;
        // The handle's input is shared with brake(), which changes these.
        in.control_interface = ruckig::ControlInterface::Position;
        in.synchronization = ruckig::Synchronization::Time;
        copy_in(in.current_position, cp);
        copy_in(in.current_velocity, cv);
        copy_in(in.current_acceleration, ca);
        copy_in(in.target_position, tp);
        copy_in(in.target_velocity, tv);
        copy_in(in.target_acceleration, ta);
        copy_in(in.max_velocity, max_v);
        copy_in(in.max_acceleration, max_a);
        copy_in(in.max_jerk, max_j);
        // std::optional<std::array> lives inline: emplace/reset never allocate.
        if (min_v != nullptr) {
            copy_in(in.min_velocity.emplace(), min_v);
        } else {
            in.min_velocity.reset();
        }
        if (min_a != nullptr) {
            copy_in(in.min_acceleration.emplace(), min_a);
        } else {
            in.min_acceleration.reset();
        }
        return step(*h, np, nv, na, info);
    } catch (...) {
        return NDAP_RUCKIG_EXCEPTION;
    }
}

template <std::size_t N>
int32_t brake(Handle<N>* h, const double* cp, const double* cv, const double* ca,
              const double* max_a, const double* max_j, const double* min_a, double* np,
              double* nv, double* na, NdapRuckigInfo* info) noexcept {
    if (h == nullptr || cp == nullptr || cv == nullptr || ca == nullptr || max_a == nullptr ||
        max_j == nullptr || np == nullptr || nv == nullptr || na == nullptr) {
        return NDAP_RUCKIG_NULL_ARGUMENT;
    }
    try {
        auto& in = h->input;
        // Velocity control to v = 0, a = 0 is the shortest stop that respects
        // the acceleration and jerk limits; a position target "here" would
        // instead overshoot and come back, since the arm cannot stop at once.
        in.control_interface = ruckig::ControlInterface::Velocity;
        // Each DoF stops as fast as its own limits allow. Time-synchronising
        // the DoFs would only lengthen the faster joints' stops, and its
        // step-2 calculation can fail (ErrorSynchronizationCalculation) in
        // the velocity interface, which a brake must never do.
        in.synchronization = ruckig::Synchronization::None;
        copy_in(in.current_position, cp);
        copy_in(in.current_velocity, cv);
        copy_in(in.current_acceleration, ca);
        // Ignored by the velocity interface, but part of the input comparison
        // in Ruckig::update: constants keep its trajectory cache hitting when
        // the caller feeds back the previous output (copying the current
        // position here would force a recalculation every cycle).
        in.target_position.fill(0.0);
        in.target_velocity.fill(0.0);
        in.target_acceleration.fill(0.0);
        in.max_velocity.fill(std::numeric_limits<double>::infinity());
        in.min_velocity.reset();
        copy_in(in.max_acceleration, max_a);
        copy_in(in.max_jerk, max_j);
        if (min_a != nullptr) {
            copy_in(in.min_acceleration.emplace(), min_a);
        } else {
            in.min_acceleration.reset();
        }
        return step(*h, np, nv, na, info);
    } catch (...) {
        return NDAP_RUCKIG_EXCEPTION;
    }
}

template <std::size_t N>
void reset(Handle<N>* h) noexcept {
    if (h != nullptr) {
        h->otg.reset();
    }
}

}  // namespace

// The C types are opaque to callers; inside they are Handle<N>.
struct NdapRuckig7 : Handle<7> {
    using Handle<7>::Handle;
};
struct NdapRuckig2 : Handle<2> {
    using Handle<2>::Handle;
};

extern "C" {

NdapRuckig7* ndap_ruckig7_create(double delta_time) {
    return create<NdapRuckig7>(delta_time);
}

void ndap_ruckig7_destroy(NdapRuckig7* handle) { delete handle; }

void ndap_ruckig7_reset(NdapRuckig7* handle) { reset<7>(handle); }

int32_t ndap_ruckig7_update(NdapRuckig7* h, const double* cp, const double* cv, const double* ca,
                            const double* tp, const double* tv, const double* ta,
                            const double* max_v, const double* max_a, const double* max_j,
                            const double* min_v, const double* min_a, double* np, double* nv,
                            double* na, NdapRuckigInfo* info) {
    return update<7>(h, cp, cv, ca, tp, tv, ta, max_v, max_a, max_j, min_v, min_a, np, nv, na,
                     info);
}

int32_t ndap_ruckig7_brake(NdapRuckig7* h, const double* cp, const double* cv, const double* ca,
                           const double* max_a, const double* max_j, const double* min_a,
                           double* np, double* nv, double* na, NdapRuckigInfo* info) {
    return brake<7>(h, cp, cv, ca, max_a, max_j, min_a, np, nv, na, info);
}

NdapRuckig2* ndap_ruckig2_create(double delta_time) {
    return create<NdapRuckig2>(delta_time);
}

void ndap_ruckig2_destroy(NdapRuckig2* handle) { delete handle; }

void ndap_ruckig2_reset(NdapRuckig2* handle) { reset<2>(handle); }

int32_t ndap_ruckig2_update(NdapRuckig2* h, const double* cp, const double* cv, const double* ca,
                            const double* tp, const double* tv, const double* ta,
                            const double* max_v, const double* max_a, const double* max_j,
                            const double* min_v, const double* min_a, double* np, double* nv,
                            double* na, NdapRuckigInfo* info) {
    return update<2>(h, cp, cv, ca, tp, tv, ta, max_v, max_a, max_j, min_v, min_a, np, nv, na,
                     info);
}

int32_t ndap_ruckig2_brake(NdapRuckig2* h, const double* cp, const double* cv, const double* ca,
                           const double* max_a, const double* max_j, const double* min_a,
                           double* np, double* nv, double* na, NdapRuckigInfo* info) {
    return brake<2>(h, cp, cv, ca, max_a, max_j, min_a, np, nv, na, info);
}

}  // extern "C"
