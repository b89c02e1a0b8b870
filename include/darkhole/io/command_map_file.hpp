#pragma once
// A command map read from FITS: a 2-D image of outputs × heights (NAXIS1 = heights, one column per actuator;
// NAXIS2 = outputs), e.g. SPHERE's interaction matrix from heights to reference slopes (NAXIS1 = 1377,
// NAXIS2 = 2480).

#include "darkhole/instrument/command_map.hpp"
#include "darkhole/io/fits.hpp"

namespace darkhole {

/// Reads a `LinearCommandMap` from `path`; `heights` is the number of actuators the loop commands. Throws
/// `FileError` for a file that is not such a matrix.
inline LinearCommandMap read_command_map(const std::filesystem::path& path, Eigen::Index heights) {
    const FitsData data = read_fits(path);
    if (data.planes.size() != 1)
        detail::fail<FileError>(path.string(), "one 2-D matrix (outputs x heights) in the primary HDU", data.planes.size(), " planes");
    const Image& m = data.planes.front();
    if (m.cols() != heights)
        detail::fail<FileError>(path.string(), "a matrix with one column per actuator (NAXIS1 = " + std::to_string(heights) + ")",
                                m.cols());
    if (!m.allFinite()) detail::fail<FileError>(path.string(), "a matrix of finite numbers");
    return LinearCommandMap(m.matrix());
}

}  // namespace darkhole
