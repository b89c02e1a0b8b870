// What driving a real bench needs, for Python: the satellite spots that measure the detector's placement (bound with
// the registration), the bench behind files, and command maps from heights to the hardware's own commands.

#include "convert.hpp"

namespace darkhole::python {

void bind_instrument(py::module_& m) {
    py::class_<CosinePattern>(m, "CosinePattern", "A cosine on the DM: `cycles` per pupil diameter at `angle_rad`, `amplitude_m` high, phase `phase_rad`.")
        .def(py::init([](double cycles, double angle_rad, double amplitude_m, double phase_rad) {
            return CosinePattern{.cycles = cycles, .angle_rad = angle_rad, .amplitude_m = amplitude_m, .phase_rad = phase_rad};
        }), py::arg("cycles") = 10.0, py::arg("angle_rad") = 0.0, py::arg("amplitude_m") = 10e-9, py::arg("phase_rad") = 0.0)
        .def_readwrite("cycles", &CosinePattern::cycles)
        .def_readwrite("angle_rad", &CosinePattern::angle_rad)
        .def_readwrite("amplitude_m", &CosinePattern::amplitude_m)
        .def_readwrite("phase_rad", &CosinePattern::phase_rad)
        .def("__repr__", [](const CosinePattern& c) {
            return repr_of("CosinePattern", {{"cycles", repr_value(c.cycles)}, {"angle_rad", repr_value(c.angle_rad)},
                                             {"amplitude_m", repr_value(c.amplitude_m)}, {"phase_rad", repr_value(c.phase_rad)}});
        });
    m.def("cosine_command", &cosine_command, py::arg("dm"), py::arg("pattern"), "The DM command (heights, m) of a cosine pattern.");
    m.def("satellite_spot_image", [](const py::object& instrument, const py::object& command, const py::object& pattern) {
        AnyInstrument inst(instrument);
        const Vector c = to_vector(command, "satellite_spot_image command"), p = to_vector(pattern, "satellite_spot_image pattern");
        py::gil_scoped_release release;
        return satellite_spot_image(inst, c, p);
    }, py::arg("instrument"), py::arg("command"), py::arg("pattern"),
          "The spots of a cosine pattern alone: (image(+pattern) + image(-pattern)) / 2 - image(command), three exposures.");

    py::class_<SpotMeasurement>(m, "SpotMeasurement", "The star's pixel, the sampling and the rotation measured from satellite spots, with their standard errors.")
        .def_readonly("centre", &SpotMeasurement::centre)
        .def_readonly("pixels_per_lambda_d", &SpotMeasurement::pixels_per_lambda_d)
        .def_readonly("rotation_rad", &SpotMeasurement::rotation_rad)
        .def_readonly("spots", &SpotMeasurement::spots, "every spot's position, pixels")
        .def_readonly("centre_uncertainty", &SpotMeasurement::centre_uncertainty)
        .def_readonly("pixels_per_lambda_d_uncertainty", &SpotMeasurement::pixels_per_lambda_d_uncertainty)
        .def_readonly("rotation_uncertainty_rad", &SpotMeasurement::rotation_uncertainty_rad)
        .def_property_readonly("placement", [](const SpotMeasurement& s) { return DetectorPlacement{s.centre, s.pixels_per_lambda_d, s.rotation_rad}; },
                               "the measurement as a DetectorPlacement")
        .def("__repr__", [](const SpotMeasurement& s) {
            return repr_of("SpotMeasurement", {{"centre", "PixelPosition(x=" + repr_value(s.centre.x) + ", y=" + repr_value(s.centre.y) + ")"},
                                               {"pixels_per_lambda_d", repr_value(s.pixels_per_lambda_d)}, {"rotation_rad", repr_value(s.rotation_rad)},
                                               {"spots", repr_value(s.spots.size())}});
        });
    m.def("measure_satellite_spots", [](const py::object& spots, const FocalGrid& grid, const std::vector<CosinePattern>& patterns) {
        return measure_satellite_spots(to_image(spots, "measure_satellite_spots spots", grid.rows(), grid.cols()), grid, patterns);
    }, py::arg("spots"), py::arg("grid"), py::arg("patterns"),
          "The placement from a spot image (satellite_spot_image of the patterns summed) on the detector's nominal `grid`.");

    py::class_<FileExchangeInstrument>(m, "FileExchangeInstrument",
                                       "A bench driven by another process through two folders: each command written as command-<n>.fits into "
                                       "`outbox`, each image awaited as image-<n>.fits in `inbox` (both through a temporary name, renamed).")
        .def(py::init([](const std::filesystem::path& outbox, const std::filesystem::path& inbox, const FocalGrid& detector, double timeout_s,
                         double poll_interval_s) {
            return FileExchangeInstrument(outbox, inbox, detector, {.timeout_s = timeout_s, .poll_interval_s = poll_interval_s});
        }), py::arg("outbox"), py::arg("inbox"), py::arg("detector"), py::arg("timeout_s") = 60.0, py::arg("poll_interval_s") = 0.002)
        .def("image", [](FileExchangeInstrument& f, const py::object& command) {
            const Vector c = to_vector(command, "FileExchangeInstrument.image command");
            py::gil_scoped_release release;
            return f.image(c);
        }, py::arg("command"), "sends `command`, waits for the bench's image and returns it")
        .def_property_readonly("focal_grid", &FileExchangeInstrument::focal_grid)
        .def_property_readonly("images_taken", &FileExchangeInstrument::images_taken)
        .def_property_readonly("sequence", &FileExchangeInstrument::sequence, "the number of the last command sent through these folders")
        .def("resume_after", &FileExchangeInstrument::resume_after, py::arg("images"))
        .def("stop_bench", &FileExchangeInstrument::stop_bench, "tells the bench to finish (writes `stop` into the outbox)")
        .def("__repr__", [](const FileExchangeInstrument& f) {
            return repr_of("FileExchangeInstrument", {{"sequence", repr_value(f.sequence())}, {"images_taken", repr_value(f.images_taken())}});
        });

    py::class_<LinearCommandMap>(m, "LinearCommandMap", "Heights to the hardware's own commands: matrix · heights + offset.")
        .def(py::init([](const Eigen::MatrixXd& matrix, const py::object& offset) {
            return LinearCommandMap(matrix, offset.is_none() ? Vector() : to_vector(offset, "LinearCommandMap offset"));
        }), py::arg("matrix"), py::arg("offset") = py::none())
        .def("__call__", [](const LinearCommandMap& map, const py::object& heights) { return map(to_vector(heights, "LinearCommandMap heights")); },
             py::arg("heights"), "the hardware's command for `heights`")
        .def_property_readonly("heights", &LinearCommandMap::heights, "heights it takes (columns)")
        .def_property_readonly("outputs", &LinearCommandMap::outputs, "commands it gives (rows)")
        .def_property_readonly("matrix", &LinearCommandMap::matrix)
        .def_property_readonly("offset", &LinearCommandMap::offset)
        .def("__repr__", [](const LinearCommandMap& map) {
            return repr_of("LinearCommandMap", {{"heights", repr_value(map.heights())}, {"outputs", repr_value(map.outputs())}});
        });
    m.def("read_command_map", &read_command_map, py::arg("path"), py::arg("heights"),
          "A command map from FITS: one 2-D matrix, outputs × heights (one column per actuator), no offset.");
}

}  // namespace darkhole::python
