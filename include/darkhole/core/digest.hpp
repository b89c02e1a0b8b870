#pragma once
// Stable digests: the same bytes give the same sixteen hex digits on every compiler, machine and run.

#include <cstdint>
#include <cstdio>
#include <string>
#include <string_view>

#include "darkhole/core/types.hpp"

namespace darkhole::detail {

/// FNV-1a's 64-bit offset basis: the digest of nothing, where every digest starts.
inline constexpr std::uint64_t fnv1a_basis = 1469598103934665603ull;
/// 64-bit FNV-1a: a digest that stays the same across compilers, machines and runs; `h` continues an earlier one.
inline std::uint64_t fnv1a(std::string_view bytes, std::uint64_t h = fnv1a_basis) {
    for (unsigned char c : bytes) h = (h ^ c) * 1099511628211ull;
    return h;
}
/// Sixteen lower-case hex digits.
inline std::string hex(std::uint64_t h) {
    char buffer[17];
    std::snprintf(buffer, sizeof buffer, "%016llx", static_cast<unsigned long long>(h));
    return buffer;
}
/// Digest of a vector's values, each written to 17 significant digits (exact for a double, whatever the byte order).
inline std::string values_digest(const Vector& values) {
    std::uint64_t h = fnv1a_basis;
    char buffer[32];
    for (Eigen::Index i = 0; i < values.size(); ++i) {
        const int n = std::snprintf(buffer, sizeof buffer, "%.17g ", values(i));
        h = fnv1a(std::string_view(buffer, static_cast<std::size_t>(n)), h);
    }
    return hex(h);
}

}  // namespace darkhole::detail
