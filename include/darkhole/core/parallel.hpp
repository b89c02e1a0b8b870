#pragma once
// Thread count of the library's parallel kernels (OpenMP when the build has it; one thread otherwise).

#include <Eigen/Core>

#ifdef _OPENMP
#include <omp.h>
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

/// The number of threads darkhole's kernels use (1 without OpenMP).
inline int threads() {
#ifdef _OPENMP
    return omp_get_max_threads();
#else
    return 1;
#endif
}

}  // namespace darkhole
