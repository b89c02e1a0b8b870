#pragma once
// Helpers shared by the tests: an independent FFT-based Fourier transform and random fields.

#include <doctest/doctest.h>
#include <unsupported/Eigen/FFT>

#include <unistd.h>

#include <filesystem>
#include <random>
#include <string>
#include <vector>

#include "darkhole/core/types.hpp"

namespace darkhole::test {

/// A fresh empty folder for one test, removed when the test process exits (its name carries the process id, so
/// tests running side by side never share one).
inline std::filesystem::path scratch(const std::string& name) {
    struct Folders {
        std::vector<std::filesystem::path> made;
        ~Folders() {
            std::error_code ignored;  // a folder a test removed itself, or cannot be removed: nothing to report at exit
            for (const auto& dir : made) std::filesystem::remove_all(dir, ignored);
        }
    };
    static Folders folders;
    const auto dir = std::filesystem::temp_directory_path() / ("darkhole_test_" + name + "_" + std::to_string(::getpid()));
    std::filesystem::remove_all(dir);
    std::filesystem::create_directories(dir);
    folders.made.push_back(dir);
    return dir;
}
inline std::size_t files_in(const std::filesystem::path& dir) {
    return static_cast<std::size_t>(std::distance(std::filesystem::directory_iterator(dir), std::filesystem::directory_iterator{}));
}

/// Random complex field with independent N(0, 1) real and imaginary parts.
inline Field random_field(Eigen::Index rows, Eigen::Index cols, unsigned seed) {
    std::mt19937 engine(seed);
    std::normal_distribution<double> normal;
    Field f(rows, cols);
    for (Eigen::Index i = 0; i < f.size(); ++i) f.data()[i] = Complex(normal(engine), normal(engine));
    return f;
}

/// Unnormalised 2-D DFT Σ f[r, c]·exp(∓2πi(r·k/K + c·l/K)) of `f` zero-padded to K×K, through Eigen's FFT.
inline Field fft2(const Field& f, int size, bool inverse = false) {
    Eigen::FFT<double> fft;
    Field padded = Field::Zero(size, size);
    padded.topLeftCorner(f.rows(), f.cols()) = f;
    Field out(size, size);
    for (int c = 0; c < size; ++c) {
        Eigen::VectorXcd in = padded.col(c).matrix(), res;
        inverse ? fft.inv(res, in) : fft.fwd(res, in);
        out.col(c) = res.array();
    }
    for (int r = 0; r < size; ++r) {
        Eigen::VectorXcd in = out.row(r).transpose().matrix(), res;
        inverse ? fft.inv(res, in) : fft.fwd(res, in);
        out.row(r) = res.transpose().array();
    }
    return out;  // Eigen's inverse includes 1/size per axis
}

/// Largest |a − b| relative to the largest |b|.
template <class A, class B>
double relative_max_difference(const A& a, const B& b) {
    return (a - b).abs().maxCoeff() / b.abs().maxCoeff();
}

}  // namespace darkhole::test
