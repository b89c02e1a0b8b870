#pragma once
// Reproducible random draws: one generator per (seed, index) and a tag, so that draw n of a simulation (an image's
// noise, a drift step, a dither) depends on the seed and n alone, and a resumed run draws what an uninterrupted one
// drew.

#include <cstdint>
#include <initializer_list>
#include <random>
#include <vector>

namespace darkhole::detail {

/// A generator seeded by the 64-bit `seed`, the 64-bit `index` and the words of `tags` (which keep different streams
/// of the same seed and index apart).
inline std::mt19937_64 seeded_engine(std::uint64_t seed, std::uint64_t index, std::initializer_list<std::uint32_t> tags = {}) {
    std::vector<std::uint32_t> words{static_cast<std::uint32_t>(seed), static_cast<std::uint32_t>(seed >> 32), static_cast<std::uint32_t>(index),
                                     static_cast<std::uint32_t>(index >> 32)};
    words.insert(words.end(), tags.begin(), tags.end());
    std::seed_seq seeds(words.begin(), words.end());
    return std::mt19937_64(seeds);
}

}  // namespace darkhole::detail
