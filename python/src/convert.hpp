#pragma once
// What the bindings share: numpy arrays checked and copied into the library's types (a wrong dtype, shape or a
// NaN is a darkhole.Error naming the argument), and the instrument a Python object can be.

#include <pybind11/eigen.h>
#include <pybind11/functional.h>
#include <pybind11/numpy.h>
#include <pybind11/operators.h>
#include <pybind11/pybind11.h>
#include <pybind11/stl.h>
#include <pybind11/stl/filesystem.h>

#include <algorithm>
#include <memory>
#include <string>

#include "darkhole/darkhole.hpp"
#include "darkhole/io/io.hpp"

namespace darkhole::python {

namespace py = pybind11;

using Model = OpticalModel<LyotCoronagraph>;
using Simulated = SimulatedInstrument<LyotCoronagraph>;
using Pairwise = PairwiseEstimator<LyotCoronagraph>;

/// `obj` as a float64 (or complex128 when `complex`) numpy array of `ndim` dimensions; anything else is refused.
inline py::array checked_array(py::handle obj, const std::string& name, int ndim, bool complex = false) {
    py::array a = py::array::ensure(obj);
    if (!a) detail::fail(name, std::string(complex ? "a complex128" : "a float64") + " numpy array", "an object of type ",
                         std::string(py::str(py::type::of(obj).attr("__name__"))));
    const py::dtype want = complex ? py::dtype::of<std::complex<double>>() : py::dtype::of<double>();
    if (!a.dtype().is(want))
        detail::fail(name, std::string(complex ? "a complex128" : "a float64") + " array", "dtype ", std::string(py::str(a.dtype())));
    if (a.ndim() != ndim) detail::fail(name, "an array of " + std::to_string(ndim) + " dimension" + (ndim > 1 ? "s" : ""), a.ndim(), " dimensions");
    return a;
}

/// A 1-D float64 array of `size` finite values (any size if negative) as a `Vector` (a copy).
inline Vector to_vector(py::handle obj, const std::string& name, Eigen::Index size = -1) {
    const auto a = py::array_t<double>(checked_array(obj, name, 1));
    const auto v = a.unchecked<1>();
    if (size >= 0 && v.shape(0) != size) detail::fail(name, std::to_string(size) + " values", v.shape(0));
    Vector out(v.shape(0));
    for (py::ssize_t i = 0; i < v.shape(0); ++i) out(i) = v(i);
    detail::require(out.allFinite(), name, "finite values");
    return out;
}

/// A 2-D float64 array (row = y, column = x) of finite values as an `Image` (a copy); `rows`/`cols` checked if ≥ 0.
inline Image to_image(py::handle obj, const std::string& name, Eigen::Index rows = -1, Eigen::Index cols = -1) {
    const auto a = py::array_t<double>(checked_array(obj, name, 2));
    const auto v = a.unchecked<2>();
    if ((rows >= 0 && v.shape(0) != rows) || (cols >= 0 && v.shape(1) != cols))
        detail::fail(name, "an array of shape (" + std::to_string(rows) + ", " + std::to_string(cols) + ")", "shape (", v.shape(0), ", ",
                     v.shape(1), ")");
    Image out(v.shape(0), v.shape(1));
    for (py::ssize_t r = 0; r < v.shape(0); ++r)
        for (py::ssize_t c = 0; c < v.shape(1); ++c) out(r, c) = v(r, c);
    detail::require(out.allFinite(), name, "finite values");
    return out;
}

/// A 2-D complex128 array as a `Field` (a copy).
inline Field to_field(py::handle obj, const std::string& name, Eigen::Index rows, Eigen::Index cols) {
    const auto a = py::array_t<std::complex<double>>(checked_array(obj, name, 2, true));
    const auto v = a.unchecked<2>();
    if (v.shape(0) != rows || v.shape(1) != cols)
        detail::fail(name, "an array of shape (" + std::to_string(rows) + ", " + std::to_string(cols) + ")", "shape (", v.shape(0), ", ",
                     v.shape(1), ")");
    Field out(rows, cols);
    for (py::ssize_t r = 0; r < rows; ++r)
        for (py::ssize_t c = 0; c < cols; ++c) out(r, c) = v(r, c);
    detail::require(out.allFinite(), name, "finite values");
    return out;
}

/// A boolean 2-D array as a `BoolMap` (a copy).
inline BoolMap to_bool_map(py::handle obj, const std::string& name, Eigen::Index rows, Eigen::Index cols) {
    py::array a = py::array::ensure(obj);
    if (!a || !a.dtype().is(py::dtype::of<bool>())) detail::fail(name, "a bool numpy array");
    if (a.ndim() != 2 || a.shape(0) != rows || a.shape(1) != cols)
        detail::fail(name, "an array of shape (" + std::to_string(rows) + ", " + std::to_string(cols) + ")");
    const auto v = py::array_t<bool>(a).unchecked<2>();
    BoolMap out(rows, cols);
    for (py::ssize_t r = 0; r < rows; ++r)
        for (py::ssize_t c = 0; c < cols; ++c) out(r, c) = v(r, c);
    return out;
}

/// A Python callable (or None) as a C++ progress hook, callable from any thread while the GIL is released: each
/// call takes the GIL. The first exception the callable raises is kept, the calls after it are skipped, and
/// `rethrow()` raises it once the C++ computation is done (an exception may not cross an OpenMP region).
class PythonProgress {
public:
    explicit PythonProgress(const py::object& callable) : state_(callable.is_none() ? nullptr : std::make_shared<State>(State{callable, {}})) {}
    template <class... Args>
    void operator()(Args... args) const {
        py::gil_scoped_acquire gil;
        if (state_->error) return;
        try {
            state_->callable(args...);
        } catch (py::error_already_set& e) {
            state_->error = std::make_shared<py::error_already_set>(std::move(e));
        }
    }
    /// The hook as `F` (`JacobianProgress`, `CalibrationProgress`), empty for None.
    template <class F>
    [[nodiscard]] F as() const {
        if (!state_) return {};
        return [self = *this](auto... args) { self(args...); };
    }
    void rethrow() const {
        if (state_ && state_->error) throw *state_->error;
    }

private:
    // shared, so that copies of the hook never touch the callable's reference count without the GIL
    struct State {
        py::object callable;
        std::shared_ptr<py::error_already_set> error;
    };
    std::shared_ptr<State> state_;
};

/// `Name(key=value, …)`: a bound class's __repr__, from the values that tell one object from another (each value
/// already written as Python writes it: `repr_value`).
inline std::string repr_of(std::string_view name, std::initializer_list<std::pair<std::string_view, std::string>> fields) {
    std::string out(name);
    out += '(';
    bool first = true;
    for (const auto& [key, value] : fields) {
        if (!first) out += ", ";
        first = false;
        out.append(key).append("=").append(value);
    }
    return out + ')';
}
/// A value as Python's repr writes it (numbers, strings, booleans, lists).
template <class T>
std::string repr_value(const T& value) {
    return std::string(py::repr(py::cast(value)));
}

/// A new numpy array holding a copy of `v`: what Python code is handed, so that it may keep it.
inline py::array_t<double> to_numpy(const Vector& v) {
    py::array_t<double> out(v.size());
    std::copy(v.data(), v.data() + v.size(), out.mutable_data());
    return out;
}

/// The loop's instrument: a `SimulatedInstrument` made in C++ (called directly), or any Python object with
/// `image(command)` and `focal_grid()` (called with the GIL held; `true_field(command)` too if it has one).
class AnyInstrument {
public:
    explicit AnyInstrument(py::object obj) : object_(std::move(obj)) {
        if (py::isinstance<Simulated>(object_)) {
            simulated_ = object_.cast<Simulated*>();
            grid_ = std::make_unique<FocalGrid>(simulated_->focal_grid());
            return;
        }
        if (!py::hasattr(object_, "image") || !py::hasattr(object_, "focal_grid"))
            detail::fail("instrument", "a SimulatedInstrument or an object with image(command) and focal_grid()");
        const py::object grid = object_.attr("focal_grid")();
        if (!py::isinstance<FocalGrid>(grid)) detail::fail("instrument.focal_grid()", "a darkhole.FocalGrid");
        grid_ = std::make_unique<FocalGrid>(grid.cast<FocalGrid>());
    }

    [[nodiscard]] const FocalGrid& focal_grid() const { return *grid_; }

    [[nodiscard]] Image image(const Vector& command) {
        if (simulated_) return simulated_->image(command);
        py::gil_scoped_acquire gil;
        const py::object image = object_.attr("image")(to_numpy(command));
        return to_image(image, "instrument.image(command)", grid_->rows(), grid_->cols());
    }

    [[nodiscard]] Field true_field(const Vector& command) const {
        if (simulated_) return simulated_->true_field(command);
        py::gil_scoped_acquire gil;
        if (!py::hasattr(object_, "true_field")) detail::fail("instrument", "an object with true_field(command) for the PerfectEstimator");
        return to_field(object_.attr("true_field")(to_numpy(command)), "instrument.true_field(command)", grid_->rows(), grid_->cols());
    }

    [[nodiscard]] long images_taken() const {
        if (simulated_) return simulated_->images_taken();
        return -1;
    }
    void resume_after(long images) {
        if (simulated_) simulated_->resume_after(images);
    }

private:
    py::object object_;
    Simulated* simulated_ = nullptr;
    std::unique_ptr<FocalGrid> grid_;
};

void bind_optics(py::module_& m);
void bind_control(py::module_& m);
void bind_experiment(py::module_& m);

}  // namespace darkhole::python
