#pragma once
// Thread count of the library's parallel kernels (OpenMP when the build has it; one thread otherwise), and a
// hint for the large buffers they fill.

#include <Eigen/Core>

#include <cstddef>
#include <cstdint>
#ifdef _OPENMP
#include <omp.h>
#endif
#ifdef __linux__
#include <sys/mman.h>
#endif
#if defined(__GLIBC__)
#include <malloc.h>
#endif

#include "darkhole/core/error.hpp"

namespace darkhole {

/// Sets the number of threads darkhole's kernels and Eigen's matrix products use.
inline void set_threads(int count) {
    detail::require(count >= 1, "set_threads count", "at least one thread", count);
#ifdef _OPENMP
    omp_set_num_threads(count);
#endif
    Eigen::setNbThreads(count);
}

/// Asks the C library (glibc) to keep the memory the kernels free for their next allocations instead of giving it
/// back to the system: the propagations allocate and free many pupil- and detector-sized buffers, and on a virtual
/// machine first touching fresh pages costs more than the products (a calibration's evaluation at 128 pupil pixels
/// measured 73 ms without, 29 ms with). Process-wide: a program calls it once at its start; a library embedding
/// darkhole in a process with its own allocator policy may leave it out. Returns whether the setting was taken.
inline bool keep_freed_memory() {
#if defined(__GLIBC__)
    return ::mallopt(M_MMAP_THRESHOLD, 32 << 20) == 1 && ::mallopt(M_TRIM_THRESHOLD, 1 << 30) == 1;
#else
    return false;
#endif
}

/// The number of threads darkhole's kernels use (1 without OpenMP).
inline int threads() {
#ifdef _OPENMP
    return omp_get_max_threads();
#else
    return 1;
#endif
}

namespace detail {

/// Asks Linux to back a large buffer with 2 MiB pages where it can: a SPHERE Jacobian is 100 MiB, and touching
/// it first page by page (4 KiB) costs tens of thousands of page faults. A hint only; elsewhere a no-op.
inline void advise_huge_pages([[maybe_unused]] void* data, [[maybe_unused]] std::size_t bytes) {
#ifdef __linux__
    constexpr std::uintptr_t huge = 2u << 20;
    const auto begin = (reinterpret_cast<std::uintptr_t>(data) + huge - 1) & ~(huge - 1);
    const auto end = (reinterpret_cast<std::uintptr_t>(data) + bytes) & ~(huge - 1);
    if (end > begin) ::madvise(reinterpret_cast<void*>(begin), end - begin, MADV_HUGEPAGE);
#endif
}

}  // namespace detail

}  // namespace darkhole
