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
#include <variant>

#include "darkhole/darkhole.hpp"
#include "darkhole/io/io.hpp"

namespace darkhole::python {

namespace py = pybind11;

using Model = OpticalModel<LyotCoronagraph>;
using Pairwise = PairwiseEstimator<LyotCoronagraph>;
/// The phase-mask policy, as the experiment room has it: one type for the vortex and the four-quadrant mask.
using PhaseMask = PhaseMaskCoronagraph<AnyPhaseMask>;
using PhaseMaskModel = OpticalModel<PhaseMask>;
using PhaseMaskPairwise = PairwiseEstimator<PhaseMask>;
/// The Lyot/APLC bench imaged on a shifted, scaled and turned detector: a simulation's truth.
using PlacedModel = OpticalModel<PlacedDetector<LyotCoronagraph>>;

/// Pair-wise probing over a model of either bound policy (Python has one PairwiseEstimator).
struct AnyPairwise {
    std::variant<Pairwise, PhaseMaskPairwise> estimator;
};

/// A simulated instrument whose truth is a model of any bound policy (Python has one SimulatedInstrument).
struct AnySimulated {
    std::variant<SimulatedInstrument<LyotCoronagraph>, SimulatedInstrument<PhaseMask>, SimulatedInstrument<PlacedDetector<LyotCoronagraph>>> instrument;
};

/// The name of `obj`'s type, for an error message.
inline std::string type_name(const py::handle& obj) { return py::str(py::type::of(obj).attr("__name__")); }

/// `obj` as a float64 (or complex128 when `complex`) numpy array of `ndim` dimensions; anything else is refused.
inline py::array checked_array(py::handle obj, const std::string& name, int ndim, bool complex = false) {
    py::array a = py::array::ensure(obj);
    if (!a) detail::fail(name, std::string(complex ? "a complex128" : "a float64") + " numpy array", "an object of type ",
                         type_name(obj));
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

/// A 2-D float64 array (row = y, column = x) as an `Image` (a copy), non-finite values kept (a raw frame's or a
/// flat's bad pixels may hold anything); `rows`/`cols` checked if ≥ 0.
inline Image to_frame(py::handle obj, const std::string& name, Eigen::Index rows = -1, Eigen::Index cols = -1) {
    const auto a = py::array_t<double>(checked_array(obj, name, 2));
    const auto v = a.unchecked<2>();
    if ((rows >= 0 && v.shape(0) != rows) || (cols >= 0 && v.shape(1) != cols))
        detail::fail(name, "an array of shape (" + std::to_string(rows) + ", " + std::to_string(cols) + ")", "shape (", v.shape(0), ", ",
                     v.shape(1), ")");
    Image out(v.shape(0), v.shape(1));
    for (py::ssize_t r = 0; r < v.shape(0); ++r)
        for (py::ssize_t c = 0; c < v.shape(1); ++c) out(r, c) = v(r, c);
    return out;
}

/// A 2-D float64 array (row = y, column = x) of finite values as an `Image` (a copy); `rows`/`cols` checked if ≥ 0.
inline Image to_image(py::handle obj, const std::string& name, Eigen::Index rows = -1, Eigen::Index cols = -1) {
    Image out = to_frame(obj, name, rows, cols);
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

/// A 1-D complex128 array of finite values as a `ComplexVector` (a copy).
inline ComplexVector to_complex_vector(py::handle obj, const std::string& name) {
    const auto a = py::array_t<std::complex<double>>(checked_array(obj, name, 1, true));
    const auto v = a.unchecked<1>();
    ComplexVector out(v.shape(0));
    for (py::ssize_t i = 0; i < v.shape(0); ++i) out(i) = v(i);
    detail::require(out.allFinite(), name, "finite values");
    return out;
}

/// `[calibration] sub_band_model`'s names: each sub-band modelled at its centre, or at its wavelengths.
inline SubBandFit sub_band_fit_from(const std::string& name) {
    const auto fit = enum_named<SubBandFit>(sub_band_fit_names, name);
    if (!fit) detail::fail("ModelCalibration sub_band_model", "\"centre\" or \"wavelengths\"", "\"", name, "\"");
    return *fit;
}
/// The name of a `SubBandFit`, as `sub_band_fit_from` reads it.
inline std::string sub_band_fit_name(SubBandFit fit) { return std::string(name_of(sub_band_fit_names, fit)); }

/// An exposure's images: a 2-D float64 array for one camera, a (cameras, rows, columns) cube for several (copies).
inline std::vector<Image> to_images(py::handle obj, const std::string& name, std::size_t cameras, Eigen::Index rows, Eigen::Index cols) {
    if (cameras == 1) return {to_image(obj, name, rows, cols)};
    const auto a = py::array_t<double>(checked_array(obj, name + " (a cube: one plane per sub-band camera)", 3));
    const auto v = a.unchecked<3>();
    if (v.shape(0) != static_cast<py::ssize_t>(cameras) || v.shape(1) != rows || v.shape(2) != cols)
        detail::fail(name, "an array of shape (" + std::to_string(cameras) + ", " + std::to_string(rows) + ", " + std::to_string(cols) + ")",
                     "shape (", v.shape(0), ", ", v.shape(1), ", ", v.shape(2), ")");
    std::vector<Image> out(cameras, Image(rows, cols));
    for (py::ssize_t b = 0; b < v.shape(0); ++b)
        for (py::ssize_t r = 0; r < rows; ++r)
            for (py::ssize_t c = 0; c < cols; ++c) out[static_cast<std::size_t>(b)](r, c) = v(b, r, c);
    for (const Image& image : out) detail::require(image.allFinite(), name, "finite values");
    return out;
}

/// Images of one shape as a new (planes, rows, columns) float64 array.
inline py::array_t<double> to_cube(const std::vector<Image>& planes) {
    const Eigen::Index rows = planes.empty() ? 0 : planes.front().rows(), cols = planes.empty() ? 0 : planes.front().cols();
    py::array_t<double> out({static_cast<py::ssize_t>(planes.size()), static_cast<py::ssize_t>(rows), static_cast<py::ssize_t>(cols)});
    auto v = out.mutable_unchecked<3>();
    for (std::size_t b = 0; b < planes.size(); ++b)
        for (Eigen::Index r = 0; r < rows; ++r)
            for (Eigen::Index c = 0; c < cols; ++c) v(static_cast<py::ssize_t>(b), r, c) = planes[b](r, c);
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

/// `obj.focal_grid`, a property or a method, as a `FocalGrid`.
inline FocalGrid grid_of(const py::object& obj, const std::string& name) {
    py::object grid = obj.attr("focal_grid");
    if (!py::isinstance<FocalGrid>(grid) && PyCallable_Check(grid.ptr())) grid = grid();
    if (!py::isinstance<FocalGrid>(grid)) detail::fail(name + ".focal_grid", "a darkhole.FocalGrid");
    return grid.cast<FocalGrid>();
}

/// An instrument object's detector grid: its `focal_grid`, a property (as the library's instruments have it) or a
/// method (as many benches' own classes do).
inline FocalGrid instrument_grid(const py::object& instrument, const std::string& name, const std::string& library_class) {
    if (!py::hasattr(instrument, "image") || !py::hasattr(instrument, "focal_grid"))
        detail::fail(name, "a " + library_class + " or an object with image(command) and focal_grid", "an object of type ",
                     type_name(instrument));
    return grid_of(instrument, name);
}

/// An instrument object's `images_taken`: a property by the accessor rule; a method is taken too, as for focal_grid.
/// Called with the GIL held.
inline long images_taken_of(const py::object& obj, const std::string& name) {
    py::object taken = obj.attr("images_taken");
    if (PyCallable_Check(taken.ptr())) taken = taken();
    if (!py::isinstance<py::int_>(taken) || py::isinstance<py::bool_>(taken))
        detail::fail(name + ".images_taken", "an integer count of exposures (a property, or a method returning it)", "an object of type ",
                     type_name(taken));
    return taken.cast<long>();
}

using Broadband = BroadbandInstrument<LyotCoronagraph>;
using Polychromatic = PolychromaticModel<LyotCoronagraph>;
using BandPairwise = BandPairwiseEstimator<LyotCoronagraph>;
using BroadbandPairwise = BroadbandPairwiseEstimator<LyotCoronagraph>;

/// `instrument` counts and resumes as the bench `obj` does, when `obj` has `images_taken` and `resume_after` (called
/// with the GIL taken); without them the instrument keeps its own count.
inline void follow_count(FunctionInstrument& instrument, const py::object& obj, const std::string& name) {
    if (py::hasattr(obj, "images_taken"))
        instrument.count = [obj, name] {
            py::gil_scoped_acquire gil;
            return images_taken_of(obj, name);
        };
    if (py::hasattr(obj, "resume_after"))
        instrument.resume = [obj](long images) {
            py::gil_scoped_acquire gil;
            obj.attr("resume_after")(images);
        };
}

/// A Python object with image(command) and focal_grid as an instrument given as functions: called with the GIL held,
/// its images (with several cameras, a (cameras, rows, columns) cube) checked and copied; `images_taken` and
/// `resume_after` used when it has them. An exception it raises leaves the C++ caller as itself.
inline FunctionInstrument python_instrument(const py::object& obj, std::vector<double> weights, const std::string& name,
                                            const std::string& library_class) {
    const FocalGrid g = instrument_grid(obj, name, library_class);
    const std::size_t cameras = weights.size();
    FunctionInstrument out(g, [obj, cameras, rows = g.rows(), cols = g.cols()](const Vector& command) {
        py::gil_scoped_acquire gil;
        return to_images(obj.attr("image")(to_numpy(command)), cameras == 1 ? "instrument.image(command)" : "instrument.image(command) over the band",
                         cameras, rows, cols);
    }, std::move(weights));
    follow_count(out, obj, name);
    return out;
}

/// The loop's instrument: a `SimulatedInstrument`, a `BroadbandInstrument` or a `FunctionInstrument` made in C++
/// (called directly), or any Python object with `image(command)` and `focal_grid` (called with the GIL held;
/// `true_field(command)` too if it has one). `weights` are the cameras' shares of the light the loop's estimator
/// expects: {1} for one camera, one per sub-band for a band estimator (whose instrument gives a cube).
class AnyInstrument {
public:
    explicit AnyInstrument(py::object obj, std::vector<double> weights = {1.0}) : object_(std::move(obj)) {
        const std::size_t cameras = weights.size();
        if (py::isinstance<AnySimulated>(object_)) {
            simulated_ = object_.cast<AnySimulated*>();
            grid_ = std::make_unique<FocalGrid>(std::visit([](const auto& s) { return s.focal_grid(); }, simulated_->instrument));
            if (cameras != 1) detail::fail("instrument", "an instrument with a camera per sub-band for a band estimator", "a SimulatedInstrument");
            return;
        }
        if (py::isinstance<Broadband>(object_)) {
            broadband_ = object_.cast<Broadband*>();
            grid_ = std::make_unique<FocalGrid>(broadband_->focal_grid());
            const std::size_t has = broadband_->camera() == BandCamera::broadband ? 1 : broadband_->truth().sub_band_count();
            if (has != cameras) detail::fail("instrument", std::to_string(cameras) + " camera(s), as the estimator expects", has, " camera(s)");
            return;
        }
        if (py::isinstance<FunctionInstrument>(object_)) {
            function_ = object_.cast<FunctionInstrument*>();
        } else {
            own_ = std::make_unique<FunctionInstrument>(python_instrument(object_, std::move(weights), "instrument", "SimulatedInstrument"));
            function_ = own_.get();
        }
        grid_ = std::make_unique<FocalGrid>(function_->focal_grid());
        if (function_->cameras() != cameras)
            detail::fail("instrument", std::to_string(cameras) + " camera(s), as the estimator expects", function_->cameras(), " camera(s)");
    }

    [[nodiscard]] const FocalGrid& focal_grid() const { return *grid_; }

    [[nodiscard]] Image image(const Vector& command) {
        if (simulated_) return std::visit([&](auto& s) { return s.image(command); }, simulated_->instrument);
        if (broadband_) return broadband_->image(command);
        return function_->image(command);
    }
    [[nodiscard]] std::vector<Image> images(const Vector& command) {
        if (simulated_) return {std::visit([&](auto& s) { return s.image(command); }, simulated_->instrument)};
        if (broadband_) return broadband_->images(command);
        return function_->images(command);
    }
    [[nodiscard]] std::vector<Image> last_sub_band_images() const {
        if (broadband_) return broadband_->last_sub_band_images();
        if (function_) return function_->last_sub_band_images();
        return {};
    }

    [[nodiscard]] Field true_field(const Vector& command) const {
        if (simulated_) return std::visit([&](const auto& s) { return s.true_field(command); }, simulated_->instrument);
        py::gil_scoped_acquire gil;
        if (broadband_ || !py::hasattr(object_, "true_field"))
            detail::fail("instrument", "an object with true_field(command) for the PerfectEstimator");
        return to_field(object_.attr("true_field")(to_numpy(command)), "instrument.true_field(command)", grid_->rows(), grid_->cols());
    }

    [[nodiscard]] long images_taken() const {
        if (simulated_) return std::visit([](const auto& s) { return s.images_taken(); }, simulated_->instrument);
        if (broadband_) return broadband_->images_taken();
        return function_->images_taken();
    }
    void resume_after(long images) {
        if (simulated_) std::visit([&](auto& s) { s.resume_after(images); }, simulated_->instrument);
        else if (broadband_) broadband_->resume_after(images);
        else function_->resume_after(images);
    }

private:
    py::object object_;
    AnySimulated* simulated_ = nullptr;
    Broadband* broadband_ = nullptr;
    FunctionInstrument* function_ = nullptr;
    std::unique_ptr<FunctionInstrument> own_;
    std::unique_ptr<FocalGrid> grid_;
};

void bind_band(py::module_& m);
void bind_band_estimation(py::module_& m);
void bind_instrument(py::module_& m);
void bind_optics(py::module_& m);
void bind_registration(py::module_& m);
void bind_control(py::module_& m);
void bind_experiment(py::module_& m);

}  // namespace darkhole::python
