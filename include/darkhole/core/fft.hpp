#pragma once
// A thin wrapper over FFTW for the square two-dimensional transforms of the angular-spectrum propagation.

#include <fftw3.h>

#include <memory>
#include <mutex>
#include <type_traits>

#include "darkhole/core/types.hpp"

namespace darkhole {

namespace detail {

/// FFTW's planner is not thread-safe (its execution is): every plan is made and destroyed under this lock.
inline std::mutex& fftw_planner_mutex() {
    static std::mutex mutex;
    return mutex;
}

}  // namespace detail

/// The unnormalised two-dimensional DFT of an n × n complex array, in place: `forward` uses e^(−2πi·k·x/n),
/// `backward` e^(+2πi·k·x/n), so backward(forward(a)) = n²·a. Index 0 is frequency 0 (no shift). One plan per
/// direction, made once (FFTW_ESTIMATE, unaligned, so any Eigen array of the right size can be transformed);
/// the transforms may run on several threads at once. Copies share the plans.
class Fft2 {
public:
    /// Plans the forward and backward n × n transforms (1 ≤ n ≤ 16384).
    explicit Fft2(int n) : n_(n) {
        detail::require(n >= 1 && n <= 16384, "Fft2 n", "a size from 1 to 16384", n);
        Field buffer(n, n);
        auto* data = reinterpret_cast<fftw_complex*>(buffer.data());
        {
            const std::lock_guard lock(detail::fftw_planner_mutex());
            forward_ = make_plan(fftw_plan_dft_2d(n, n, data, data, FFTW_FORWARD, FFTW_ESTIMATE | FFTW_UNALIGNED));
            backward_ = make_plan(fftw_plan_dft_2d(n, n, data, data, FFTW_BACKWARD, FFTW_ESTIMATE | FFTW_UNALIGNED));
        }
        detail::require(forward_ && backward_, "Fft2 n", "a size FFTW can plan", n);
    }

    /// The side n of the arrays it transforms.
    [[nodiscard]] int size() const { return n_; }
    /// a ← DFT(a).
    void forward(Field& a) const { execute(forward_, a); }
    /// a ← n²·DFT⁻¹(a).
    void backward(Field& a) const { execute(backward_, a); }

private:
    using Plan = std::shared_ptr<std::remove_pointer_t<fftw_plan>>;

    static Plan make_plan(fftw_plan plan) {
        if (plan == nullptr) return {};
        return {plan, [](fftw_plan p) {
                    const std::lock_guard lock(detail::fftw_planner_mutex());
                    fftw_destroy_plan(p);
                }};
    }
    void execute(const Plan& plan, Field& a) const {
        detail::require_shape(a, n_, n_, "Fft2 array");
        // A square transform commutes with transposition, so Eigen's column-major storage needs no reordering.
        auto* data = reinterpret_cast<fftw_complex*>(a.data());
        fftw_execute_dft(plan.get(), data, data);
    }

    int n_;
    Plan forward_, backward_;
};

}  // namespace darkhole
