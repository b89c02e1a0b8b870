// A detector of its own against the optics, for Python: where its pixels sit on the focal plane (the placement the
// satellite spots measure), and a model's fields resampled at its pixels (the registration the estimator, the
// Jacobian and the calibration take), and a model imaged on such a detector (a simulated bench's truth). Bound before
// the control, whose signatures name them.

#include "convert.hpp"

namespace darkhole::python {

void bind_registration(py::module_& m) {
    py::class_<PixelPosition>(m, "PixelPosition", "A detector position in pixels: x along the columns, y along the rows.")
        .def(py::init([](double x, double y) { return PixelPosition{x, y}; }), py::arg("x") = 0.0, py::arg("y") = 0.0)
        .def_readwrite("x", &PixelPosition::x)
        .def_readwrite("y", &PixelPosition::y)
        .def("__repr__", [](const PixelPosition& p) { return repr_of("PixelPosition", {{"x", repr_value(p.x)}, {"y", repr_value(p.y)}}); });

    py::class_<DetectorPlacement>(m, "DetectorPlacement",
                                  "Where a detector's pixels sit on the optics' focal plane: the star's pixel, the sampling, and the detector's "
                                  "rotation against the optics' axes (counter-clockwise), as satellite spots measure them.")
        .def(py::init([](const PixelPosition& star, double pixels_per_lambda_d, double rotation_rad) {
            DetectorPlacement p{star, pixels_per_lambda_d, rotation_rad};
            p.validate();
            return p;
        }), py::arg("star"), py::arg("pixels_per_lambda_d"), py::arg("rotation_rad") = 0.0)
        .def_static("of", &DetectorPlacement::of, py::arg("grid"), "the placement of a detector that is exactly `grid`")
        .def("moved", &DetectorPlacement::moved, py::arg("dx_px"), py::arg("dy_px"), py::arg("turn_rad"),
             "this placement with the star moved by (dx_px, dy_px) and the detector turned by turn_rad further")
        .def("lambda_d", [](const DetectorPlacement& p, double col, double row) {
            const FocalPosition f = p.lambda_d(col, row);
            return std::make_tuple(f.x, f.y);
        }, py::arg("col"), py::arg("row"), "the optics' focal-plane position (x, y in λ/D) a detector position sees")
        .def("at_wavelength_ratio", &DetectorPlacement::at_wavelength_ratio, py::arg("ratio"),
             "the same detector seen at `ratio` times the wavelength: star and rotation kept, ratio times the pixels per λ/D")
        .def("detector_grid", &DetectorPlacement::detector_grid, py::arg("rows"), py::arg("cols"),
             "the detector's own grid: images from this detector, and dark holes drawn on them, live on it")
        .def_readonly("star", &DetectorPlacement::star)
        .def_readonly("pixels_per_lambda_d", &DetectorPlacement::pixels_per_lambda_d)
        .def_readonly("rotation_rad", &DetectorPlacement::rotation_rad)
        .def("__repr__", [](const DetectorPlacement& p) {
            return repr_of("DetectorPlacement", {{"star", "PixelPosition(x=" + repr_value(p.star.x) + ", y=" + repr_value(p.star.y) + ")"},
                                                 {"pixels_per_lambda_d", repr_value(p.pixels_per_lambda_d)}, {"rotation_rad", repr_value(p.rotation_rad)}});
        });

    // the placed-detector model's class is bound with the optics (SimulatedInstrument takes it); what names the
    // placement is bound here, after it
    auto placed_model = py::reinterpret_borrow<py::class_<PlacedModel>>(m.attr("PlacedDetectorModel"));
    placed_model.def_property_readonly("placement", [](const PlacedModel& model) { return model.coronagraph().placement(); }, "where the detector sits");
    m.def("on_placed_detector", [](const Model& model, const DetectorPlacement& placement, int rows, int cols) {
        detail::require(rows >= 1 && cols >= 1, "on_placed_detector rows/cols", "a detector of at least one pixel", rows, " x ", cols);
        py::gil_scoped_release release;
        return on_placed_detector(model, placement, rows, cols);
    }, py::arg("model"), py::arg("placement"), py::arg("rows"), py::arg("cols"),
          "`model` (optics, DMs, aberrations) imaged on a rows x cols detector placed as `placement` says: the exact Fourier sum, for "
          "any rotation (a simulated bench's truth; the estimator's model stays on its own grid, with a Registration).");

    py::class_<Registration>(m, "Registration",
                             "A model's detector fields resampled at the pixels of a dark hole on a placed detector: each detector pixel reads "
                             "taps x taps model pixels around the position it sees, with band-limited interpolation weights.")
        .def_static("of", [](const Model& model, const DetectorPlacement& placement, const Region& dark_hole, int taps) {
            return Registration::of(model, placement, dark_hole, taps);
        }, py::arg("model"), py::arg("placement"), py::arg("dark_hole"), py::arg("taps") = Registration::default_taps,
                    "the registration of the model's focal grid (band limit from its Lyot stop) on a detector; dark_hole on "
                    "placement.detector_grid(rows, cols)")
        .def_static("coverable_region", &Registration::coverable_region, py::arg("model_grid"), py::arg("placement"), py::arg("detector"),
                    py::arg("taps") = Registration::default_taps,
                    "the pixels of `detector` (a grid from placement.detector_grid) a registration of model_grid can resample")
        .def_property_readonly("placement", &Registration::placement, "the detector placement it resamples to")
        .def_property_readonly("dark_hole", &Registration::dark_hole, "the dark hole, on the detector")
        .def_property_readonly("model_region", &Registration::model_region, "the model pixels the resampling reads, on the model's focal grid")
        .def_property_readonly("taps", &Registration::taps, "taps per axis of each pixel's stencil")
        .def("resample", [](const Registration& r, const py::object& model_field) {
            const FocalGrid& g = r.model_region().grid();
            return r.resample(to_field(model_field, "Registration.resample model_field", g.rows(), g.cols()));
        }, py::arg("model_field"), "a model field on the model's whole focal grid (complex 2-D) at the dark hole's detector pixels")
        .def("resample_adjoint", [](const Registration& r, const py::object& values) {
            return r.resample_adjoint(to_complex_vector(values, "Registration.resample_adjoint values"));
        }, py::arg("values"), "the adjoint of resample: values at the dark hole's pixels spread back onto the model's focal grid")
        .def("__repr__", [](const Registration& r) {
            return repr_of("Registration", {{"pixels", repr_value(r.dark_hole().count())}, {"model_pixels", repr_value(r.model_region().count())},
                                            {"taps", repr_value(r.taps())}});
        });
}

}  // namespace darkhole::python
