#pragma once
// Stable digests for the experiment room: of configuration text (CFGHASH), of input files, and of what a Jacobian
// depends on (its cache key).

#include <filesystem>
#include <fstream>
#include <iterator>
#include <string>
#include <string_view>

#include "darkhole/core/digest.hpp"

namespace darkhole::detail {

/// Digest of a file's bytes.
inline std::string file_digest(const std::filesystem::path& path) {
    std::ifstream in(path, std::ios::binary);
    const std::string bytes((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
    return hex(fnv1a(bytes));
}

}  // namespace darkhole::detail
