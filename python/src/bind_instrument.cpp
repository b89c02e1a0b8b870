// What driving a real bench needs, for Python: instruments given as functions, the satellite spots that measure the
// detector's placement (bound with the registration), the bench behind files, calibration frames from raw counts to
// normalised intensity, and command maps from heights to the hardware's own commands.

#include "convert.hpp"

namespace darkhole::python {

namespace {

/// A Python object with `image(command)` and `focal_grid` as the device under the library's instrument wrappers
/// (`CountingCamera`, `MappedInstrument`): called with the GIL taken, its images copied as they come (a bench's bad
/// pixels may hold anything; the calibration makes them NaN). It counts its exposures unless the object does.
class PythonDevice {
public:
    PythonDevice(py::object device, std::string name)
        : device_(std::move(device)), name_(std::move(name)), grid_(instrument_grid(device_, name_, "FileExchangeInstrument")) {}

    [[nodiscard]] Image image(const Vector& command) {
        py::gil_scoped_acquire gil;
        Image out = to_frame(device_.attr("image")(to_numpy(command)), name_ + ".image(command)", grid_.rows(), grid_.cols());
        ++taken_;
        return out;
    }
    [[nodiscard]] FocalGrid focal_grid() const { return grid_; }
    [[nodiscard]] long images_taken() const {
        py::gil_scoped_acquire gil;
        return py::hasattr(device_, "images_taken") ? images_taken_of(device_, name_) : taken_;
    }
    void resume_after(long images) {
        py::gil_scoped_acquire gil;
        taken_ = images;
        if (py::hasattr(device_, "resume_after")) device_.attr("resume_after")(images);
    }
    [[nodiscard]] const py::object& object() const { return device_; }

private:
    py::object device_;
    std::string name_;
    FocalGrid grid_;
    long taken_ = 0;
};

/// `CountingCamera` over a Python device, for Python: a raw camera the `CalibratedInstrument` reads.
class PythonCountingCamera {
public:
    PythonCountingCamera(py::object device, double exposure_s) : device_(std::move(device), "CountingCamera device"), camera_(device_, exposure_s) {}
    PythonCountingCamera(const PythonCountingCamera&) = delete;  // the camera points at the device
    PythonCountingCamera& operator=(const PythonCountingCamera&) = delete;

    [[nodiscard]] CountingCamera<PythonDevice>& camera() { return camera_; }
    [[nodiscard]] const CountingCamera<PythonDevice>& camera() const { return camera_; }
    [[nodiscard]] const py::object& device() const { return device_.object(); }

private:
    PythonDevice device_;
    CountingCamera<PythonDevice> camera_;
};

/// A Python raw camera (`raw_image(command)`, `exposure_s`, `focal_grid`, a `CountingCamera` or a bench's own) as the
/// library's `RawCamera`; called with the GIL taken, the exposure read at every frame (a bench may change it).
class PythonRawCamera {
public:
    explicit PythonRawCamera(py::object camera) : camera_(std::move(camera)), grid_(grid_of_camera(camera_)) {}

    /// The camera's grid, once it is seen to be a raw camera.
    static FocalGrid grid_of_camera(const py::object& camera) {
        if (!py::hasattr(camera, "raw_image") || !py::hasattr(camera, "exposure_s") || !py::hasattr(camera, "focal_grid"))
            detail::fail("CalibratedInstrument camera", "a CountingCamera or an object with raw_image(command), exposure_s and focal_grid",
                         "an object of type ", type_name(camera));
        return grid_of(camera, "CalibratedInstrument camera");
    }
    [[nodiscard]] Image raw_image(const Vector& command) {
        py::gil_scoped_acquire gil;
        return to_frame(camera_.attr("raw_image")(to_numpy(command)), "CalibratedInstrument camera.raw_image(command)", grid_.rows(), grid_.cols());
    }
    [[nodiscard]] double exposure_s() const {
        py::gil_scoped_acquire gil;
        py::object exposure = camera_.attr("exposure_s");
        if (PyCallable_Check(exposure.ptr())) exposure = exposure();
        if (!py::isinstance<py::float_>(exposure) && !py::isinstance<py::int_>(exposure))
            detail::fail("CalibratedInstrument camera.exposure_s", "a number of seconds", "an object of type ", type_name(exposure));
        return exposure.cast<double>();
    }
    [[nodiscard]] FocalGrid focal_grid() const { return grid_; }
    [[nodiscard]] const py::object& object() const { return camera_; }

private:
    py::object camera_;
    FocalGrid grid_;
};

/// `CalibratedInstrument` over a Python raw camera, for Python: a `FunctionInstrument`, so the loop and
/// `run_experiment` call it from C++ (its bad pixels NaN, which the estimator and the metrics leave out).
class PythonCalibratedInstrument : public FunctionInstrument {
public:
    PythonCalibratedInstrument(py::object camera, DetectorCalibration calibration)
        : FunctionInstrument(PythonRawCamera::grid_of_camera(camera), [this](const Vector& c) { return std::vector<Image>{calibrated_.image(c)}; }),
          raw_(std::move(camera)), calibrated_(raw_, std::move(calibration)) {
        const Image& background = calibrated_.calibration().background_rate();
        if (background.rows() != focal_grid().rows() || background.cols() != focal_grid().cols())
            detail::fail("CalibratedInstrument calibration", "frames of the camera's shape (" + std::to_string(focal_grid().rows()) + ", " +
                         std::to_string(focal_grid().cols()) + ")", "shape (", background.rows(), ", ", background.cols(), ")");
        follow_count(*this, raw_.object(), "CalibratedInstrument camera");
    }
    PythonCalibratedInstrument(const PythonCalibratedInstrument&) = delete;  // the functions point at this object
    PythonCalibratedInstrument& operator=(const PythonCalibratedInstrument&) = delete;

    [[nodiscard]] const DetectorCalibration& calibration() const { return calibrated_.calibration(); }
    [[nodiscard]] const py::object& camera() const { return raw_.object(); }

private:
    PythonRawCamera raw_;
    CalibratedInstrument<PythonRawCamera> calibrated_;
};

/// `MappedInstrument` over a Python device that takes the hardware's own commands, for Python: a `FunctionInstrument`.
class PythonMappedInstrument : public FunctionInstrument {
public:
    PythonMappedInstrument(py::object device, LinearCommandMap map)
        : FunctionInstrument(instrument_grid(device, "MappedInstrument device", "FileExchangeInstrument"),
                             [this](const Vector& heights) { return std::vector<Image>{mapped_.image(heights)}; }),
          device_(std::move(device), "MappedInstrument device"), mapped_(device_, std::move(map)) {
        count = [this] { return mapped_.images_taken(); };
        resume = [this](long images) { mapped_.resume_after(images); };
    }
    PythonMappedInstrument(const PythonMappedInstrument&) = delete;  // the functions point at this object
    PythonMappedInstrument& operator=(const PythonMappedInstrument&) = delete;

    [[nodiscard]] const LinearCommandMap& map() const { return mapped_.map(); }
    [[nodiscard]] const py::object& device() const { return device_.object(); }

private:
    PythonDevice device_;
    MappedInstrument<PythonDevice> mapped_;
};

/// An optional frame argument: None is the library's default (empty).
Image optional_frame(const py::object& frame, const std::string& name, Eigen::Index rows, Eigen::Index cols) {
    return frame.is_none() ? Image() : to_frame(frame, name, rows, cols);
}

}  // namespace

void bind_instrument(py::module_& m) {
    py::class_<FunctionInstrument>(m, "FunctionInstrument",
                                   "An instrument given as functions, called from C++ directly by the loop and run_experiment: the bench an "
                                   "ExperimentSpec simulates (ExperimentSpec.simulated_bench), and the base of the calibrated and mapped instruments.")
        .def("image", [](FunctionInstrument& f, const py::object& command) -> py::array {
            const Vector c = to_vector(command, "FunctionInstrument.image command");
            if (f.cameras() == 1) return py::cast(f.image(c));
            return to_cube(f.images(c));
        }, py::arg("command"), "One exposure: a 2-D image from one camera, a (cameras, rows, columns) cube from a camera per sub-band.")
        .def_property_readonly("focal_grid", &FunctionInstrument::focal_grid, "The detector grid.")
        .def_property_readonly("cameras", &FunctionInstrument::cameras, "Images per exposure: 1, or one per sub-band.")
        .def_property_readonly("weights", &FunctionInstrument::weights, "Each camera's share of the light.")
        .def_property_readonly("images_taken", &FunctionInstrument::images_taken, "Exposures taken so far.")
        .def("resume_after", &FunctionInstrument::resume_after, py::arg("images"), "Continues as if `images` exposures had been taken.")
        .def("__repr__", [](const FunctionInstrument& f) {
            return repr_of("FunctionInstrument", {{"cameras", repr_value(f.cameras())}, {"rows", repr_value(f.focal_grid().rows())},
                                                  {"cols", repr_value(f.focal_grid().cols())}, {"images_taken", repr_value(f.images_taken())}});
        });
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
    m.def("measure_satellite_spots", [](const py::object& spots, const FocalGrid& grid, const std::vector<CosinePattern>& patterns,
                                        const py::object& model_spots) {
        const Image image = to_image(spots, "measure_satellite_spots spots", grid.rows(), grid.cols());
        if (model_spots.is_none()) return measure_satellite_spots(image, grid, patterns);
        const Image own = to_image(model_spots, "measure_satellite_spots model_spots", grid.rows(), grid.cols());
        return measure_satellite_spots(image, grid, patterns, &own);
    }, py::arg("spots"), py::arg("grid"), py::arg("patterns"), py::arg("model_spots") = py::none(),
          "The placement from a spot image (satellite_spot_image of the patterns summed) on the detector's nominal `grid`; with "
          "`model_spots` (the model's own spot image of the same patterns on `grid`) each spot is a fit of the model's spot, not a "
          "windowed centroid.");

    py::class_<FileExchangeInstrument>(m, "FileExchangeInstrument",
                                       "A bench driven by another process through two folders: each command written as command-<n>.fits into "
                                       "`outbox`, each image awaited as image-<n>.fits in `inbox` (both through a temporary name, renamed).")
        .def(py::init([](const std::filesystem::path& outbox, const std::filesystem::path& inbox, const FocalGrid& detector, double timeout_s,
                         double poll_interval_s, const std::vector<Eigen::Index>& dm_actuators, const std::vector<double>& wavelengths) {
            return FileExchangeInstrument(outbox, inbox, detector, {.timeout_s = timeout_s, .poll_interval_s = poll_interval_s, .dm_actuators = dm_actuators,
                                                                    .wavelengths = wavelengths});
        }), py::arg("outbox"), py::arg("inbox"), py::arg("detector"), py::arg("timeout_s") = 60.0, py::arg("poll_interval_s") = 0.002,
             py::arg("dm_actuators") = std::vector<Eigen::Index>{}, py::arg("wavelengths") = std::vector<double>{},
             "dm_actuators: each DM's actuators in the command's order, written into every command's header as NDM, DM<k>FRST, DM<k>CNT "
             "(empty: none); wavelengths: the centre of each sub-band camera's filter [m], evenly spaced, when every image is a cube of "
             "sub-band images (CTYPE3 = 'WAVE', CRVAL3, CDELT3; empty: one image per command)")
        .def("image", [](FileExchangeInstrument& f, const py::object& command) -> py::array {
            const Vector c = to_vector(command, "FileExchangeInstrument.image command");
            std::vector<Image> planes;
            {
                py::gil_scoped_release release;
                planes = f.images(c);
            }
            if (planes.size() == 1) return py::cast(std::move(planes.front()));
            return to_cube(planes);
        }, py::arg("command"), "sends `command`, waits for the bench's answer and returns it: a 2-D image, or with `wavelengths` a "
                               "(sub-bands, rows, columns) cube")
        .def_property_readonly("focal_grid", &FileExchangeInstrument::focal_grid)
        .def_property_readonly("images_taken", &FileExchangeInstrument::images_taken)
        .def_property_readonly("sequence", &FileExchangeInstrument::sequence, "the number of the last command sent through these folders")
        .def("resume_after", &FileExchangeInstrument::resume_after, py::arg("images"))
        .def("stop_bench", &FileExchangeInstrument::stop_bench, "tells the bench to finish (writes `stop` into the outbox)")
        .def("__repr__", [](const FileExchangeInstrument& f) {
            return repr_of("FileExchangeInstrument", {{"sequence", repr_value(f.sequence())}, {"images_taken", repr_value(f.images_taken())}});
        });


    py::class_<OffAxisPeak>(m, "OffAxisPeak", "The off-axis PSF's peak rate: counts per second in its peak, as seen without the neutral density.")
        .def(py::init([](double rate) { return OffAxisPeak{rate}; }), py::arg("counts_per_second"))
        .def_readonly("counts_per_second", &OffAxisPeak::counts_per_second)
        .def("__repr__", [](const OffAxisPeak& p) { return repr_of("OffAxisPeak", {{"counts_per_second", repr_value(p.counts_per_second)}}); });
    py::class_<DetectorCalibration>(m, "DetectorCalibration",
                                    "The frames of one detector setting and the normalisation: (raw / exposure - background) / flat / peak "
                                    "rate, bad pixels NaN.")
        .def(py::init([](const py::object& background, const OffAxisPeak& peak, const py::object& flat, const py::object& bad_pixels) {
            const Image b = to_image(background, "DetectorCalibration background_rate");
            return DetectorCalibration(b, optional_frame(flat, "DetectorCalibration flat", b.rows(), b.cols()),
                                       optional_frame(bad_pixels, "DetectorCalibration bad_pixels", b.rows(), b.cols()), peak);
        }), py::arg("background_rate"), py::arg("peak"), py::arg("flat") = py::none(), py::arg("bad_pixels") = py::none(),
             "background_rate: counts per second with the source off; peak: the off-axis PSF's peak rate "
             "(DetectorCalibration.measure_peak); flat: relative response (None: uniform); bad_pixels: non-zero marks a bad "
             "pixel (None: none).")
        .def_static("measure_peak", [](const py::object& frame, double exposure_s, double transmission, double peak_fraction, const py::object& background,
                                       const py::object& flat, const py::object& bad_pixels) {
            const Image b = to_image(background, "measure_peak background_rate");
            return DetectorCalibration::measure_peak(to_frame(frame, "measure_peak frame", b.rows(), b.cols()), exposure_s, transmission, peak_fraction, b,
                                                     optional_frame(flat, "measure_peak flat", b.rows(), b.cols()),
                                                     optional_frame(bad_pixels, "measure_peak bad_pixels", b.rows(), b.cols()));
        }, py::arg("frame"), py::arg("exposure_s"), py::arg("transmission"), py::arg("peak_fraction"), py::arg("background_rate"),
                    py::arg("flat") = py::none(), py::arg("bad_pixels") = py::none(),
                    "The peak rate from a PSF frame through a neutral density of `transmission` over `exposure_s`: the brightest good "
                    "pixel after background and flat, divided by `peak_fraction` (the model's brightest-pixel share of the peak), the "
                    "exposure and the transmission.")
        .def("normalize", [](const DetectorCalibration& c, const py::object& raw, double exposure_s) {
            return c.normalize(to_frame(raw, "DetectorCalibration.normalize raw", c.background_rate().rows(), c.background_rate().cols()), exposure_s);
        }, py::arg("raw"), py::arg("exposure_s"), "Normalised intensity from raw counts over `exposure_s`; bad and non-finite pixels NaN (a new array).")
        .def_property_readonly("background_rate", &DetectorCalibration::background_rate, "counts per second per pixel")
        .def_property_readonly("flat", &DetectorCalibration::flat, "relative gain per pixel")
        .def_property_readonly("bad_pixels", &DetectorCalibration::bad_pixels, "non-zero: bad")
        .def_property_readonly("peak", &DetectorCalibration::peak)
        .def("__repr__", [](const DetectorCalibration& c) {
            return repr_of("DetectorCalibration", {{"rows", repr_value(c.background_rate().rows())}, {"cols", repr_value(c.background_rate().cols())},
                                                   {"bad_pixels", repr_value((c.bad_pixels() != 0).count())},
                                                   {"peak_counts_per_second", repr_value(c.peak().counts_per_second)}});
        });
    py::class_<PythonCountingCamera>(m, "CountingCamera",
                                     "A device's images seen as raw counts over `exposure_s` (a bench behind files that sends frames as they come "
                                     "off the detector): the camera a CalibratedInstrument reads.")
        .def(py::init<py::object, double>(), py::arg("device"), py::arg("exposure_s"),
             "device: a FileExchangeInstrument, or any object with image(command) and focal_grid")
        .def("raw_image", [](PythonCountingCamera& c, const py::object& command) {
            return c.camera().raw_image(to_vector(command, "CountingCamera.raw_image command"));
        }, py::arg("command"), "the device's image at `command`, as counts (a new array)")
        .def_property_readonly("exposure_s", [](const PythonCountingCamera& c) { return c.camera().exposure_s(); })
        .def_property_readonly("focal_grid", [](const PythonCountingCamera& c) { return c.camera().focal_grid(); })
        .def_property_readonly("images_taken", [](const PythonCountingCamera& c) { return c.camera().images_taken(); })
        .def("resume_after", [](PythonCountingCamera& c, long images) { c.camera().resume_after(images); }, py::arg("images"))
        .def_property_readonly("device", &PythonCountingCamera::device)
        .def("__repr__", [](const PythonCountingCamera& c) {
            return repr_of("CountingCamera", {{"exposure_s", repr_value(c.camera().exposure_s())}, {"images_taken", repr_value(c.camera().images_taken())}});
        });
    py::class_<PythonCalibratedInstrument, FunctionInstrument>(m, "CalibratedInstrument",
                                                               "An instrument over a raw camera: every frame through the detector calibration, "
                                                               "in normalised intensity (bad pixels NaN).")
        .def(py::init<py::object, DetectorCalibration>(), py::arg("camera"), py::arg("calibration"),
             "camera: a CountingCamera, or any object with raw_image(command), exposure_s and focal_grid")
        .def_property_readonly("calibration", &PythonCalibratedInstrument::calibration, py::return_value_policy::reference_internal)
        .def_property_readonly("camera", &PythonCalibratedInstrument::camera)
        .def("__repr__", [](const PythonCalibratedInstrument& c) {
            return repr_of("CalibratedInstrument", {{"rows", repr_value(c.focal_grid().rows())}, {"cols", repr_value(c.focal_grid().cols())},
                                                    {"images_taken", repr_value(c.images_taken())}});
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
    py::class_<PythonMappedInstrument, FunctionInstrument>(m, "MappedInstrument",
                                                           "An instrument over a device that takes the hardware's own commands (slopes, "
                                                           "voltages): the loop's heights go through the map first.")
        .def(py::init<py::object, LinearCommandMap>(), py::arg("device"), py::arg("map"),
             "device: a FileExchangeInstrument, or any object with image(mapped command) and focal_grid")
        .def_property_readonly("map", &PythonMappedInstrument::map, py::return_value_policy::reference_internal)
        .def_property_readonly("device", &PythonMappedInstrument::device)
        .def("__repr__", [](const PythonMappedInstrument& mi) {
            return repr_of("MappedInstrument", {{"heights", repr_value(mi.map().heights())}, {"outputs", repr_value(mi.map().outputs())},
                                                {"images_taken", repr_value(mi.images_taken())}});
        });
}

}  // namespace darkhole::python
