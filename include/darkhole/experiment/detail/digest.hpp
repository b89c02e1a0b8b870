#pragma once
// Stable digests for the experiment room: of configuration text (CFGHASH), of input files, and of what a Jacobian
// depends on (its cache key).

#include <cstdint>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <iterator>
#include <string>
#include <string_view>

namespace darkhole::detail {

/// 64-bit FNV-1a: a digest that stays the same across compilers, machines and runs.
inline std::uint64_t fnv1a(std::string_view bytes, std::uint64_t h = 1469598103934665603ull) {
    for (unsigned char c : bytes) h = (h ^ c) * 1099511628211ull;
    return h;
}
/// Sixteen lower-case hex digits.
inline std::string hex(std::uint64_t h) {
    char buffer[17];
    std::snprintf(buffer, sizeof buffer, "%016llx", static_cast<unsigned long long>(h));
    return buffer;
}
/// Digest of a file's bytes.
inline std::string file_digest(const std::filesystem::path& path) {
    std::ifstream in(path, std::ios::binary);
    const std::string bytes((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
    return hex(fnv1a(bytes));
}

}  // namespace darkhole::detail
