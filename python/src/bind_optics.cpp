// Grids, masks and regions, aberrations, the DM, the SPHERE preset, the optical model, the simulated
// instrument, the metrics and FITS files.

#include "convert.hpp"

namespace darkhole::python {

namespace {

Side side_named(const std::string& side) {
    if (side == "bottom") return Side::bottom;
    if (side == "top") return Side::top;
    if (side == "left") return Side::left;
    if (side == "right") return Side::right;
    detail::fail("side", "one of \"bottom\", \"top\", \"left\", \"right\"", "\"", side, "\"");
}

Aberrations make_aberrations(const py::object& log_amplitude, const py::object& phase) {
    Aberrations a;
    if (!log_amplitude.is_none()) a.log_amplitude = to_image(log_amplitude, "Aberrations log_amplitude");
    if (!phase.is_none()) a.phase = to_image(phase, "Aberrations phase");
    return a;
}

FitsHeader header_from(const py::dict& keywords) {
    FitsHeader header;
    for (const auto& [key, value] : keywords) {
        const std::string k = py::str(key);
        if (py::isinstance<py::bool_>(value)) header.push_back({k, value.cast<bool>()});
        else if (py::isinstance<py::int_>(value)) header.push_back({k, value.cast<long>()});
        else if (py::isinstance<py::float_>(value)) header.push_back({k, value.cast<double>()});
        else if (py::isinstance<py::str>(value)) header.push_back({k, value.cast<std::string>()});
        else detail::fail("write_fits header " + k, "a bool, int, float or str value");
    }
    return header;
}

/// The methods every optical model has, whatever its coronagraph, on its Python class `cls` (`name` in errors).
template <class M>
void bind_model_methods(py::class_<M>& cls, const std::string& name) {
    cls.def("dm_distance_m", &M::dm_distance_m, py::arg("i"), "DM i's distance from the pupil plane (m)")
        .def_property_readonly("beam_diameter_m", &M::beam_diameter_m, "the pupil's diameter on the DMs (m); 0 with every DM in the pupil")
        .def_property_readonly("actuator_count", &M::actuator_count)
        .def_property_readonly("wavelength_m", &M::wavelength_m)
        .def_property_readonly("dm_count", &M::dm_count)
        .def("dm", [](const M& model, std::size_t i) -> const DeformableMirror& { return model.dm(i); }, py::arg("i") = 0,
             py::return_value_policy::reference_internal)
        .def_property_readonly("focal_grid", &M::focal_grid, "the detector grid")
        .def_property_readonly("pupil_grid", &M::pupil_grid, "the pupil-plane grid")
        .def("flat_command", &M::flat_command, "a command of zeros (every actuator of every DM)")
        .def_property_readonly("aberrations", &M::aberrations, "the entrance aberrations the model knows")
        .def_property_readonly("entrance_amplitude", &M::entrance_amplitude, "the pupil times the apodizer on the pupil grid")
        .def("with_aberrations", &M::with_aberrations, py::arg("aberrations"), "the same bench with other aberrations")
        .def("normalized_intensity", [name](const M& model, const py::object& command) {
            const Vector c = to_vector(command, name + ".normalized_intensity command", model.actuator_count());
            py::gil_scoped_release release;
            return model.normalized_intensity(c);
        }, py::arg("command"), "the image in units of the off-axis PSF's peak (a new array)")
        .def("detector_field", [name](const M& model, const py::object& command) {
            const Vector c = to_vector(command, name + ".detector_field command", model.actuator_count());
            py::gil_scoped_release release;
            return model.detector_field(c);
        }, py::arg("command"), "the complex field on the detector, normalised like the image (a new array)")
        .def("dm_phase", [name](const M& model, const py::object& command) {
            return model.dm_phase(to_vector(command, name + ".dm_phase command", model.actuator_count()));
        }, py::arg("command"))
        .def("off_axis_psf", &M::off_axis_psf)
        .def("__repr__", [name](const M& model) {
            return repr_of(name, {{"wavelength_m", repr_value(model.wavelength_m())}, {"pupil_pixels", repr_value(model.pupil_grid().pixels_across())},
                                  {"detector_rows", repr_value(model.focal_grid().rows())}, {"detector_cols", repr_value(model.focal_grid().cols())},
                                  {"dms", repr_value(model.dm_count())}, {"actuator_count", repr_value(model.actuator_count())}});
        });
}

/// A phase mask given from Python: a VortexMask or a FourQuadrantMask.
AnyPhaseMask phase_mask_from(const py::object& fpm) {
    if (py::isinstance<VortexMask>(fpm)) return fpm.cast<VortexMask>();
    if (py::isinstance<FourQuadrantMask>(fpm)) return fpm.cast<FourQuadrantMask>();
    detail::fail("PhaseMaskModel fpm", "a darkhole.VortexMask or a darkhole.FourQuadrantMask", "an object of type ", type_name(fpm));
}

/// `SimulatedInstrument(truth, noise)` of any bound policy: the simulated bench whose truth is `truth`.
template <class C>
AnySimulated simulated_of(OpticalModel<C> truth, const NoiseOptions& noise) {
    return {SimulatedInstrument<C>(std::move(truth), noise)};
}

}  // namespace

void bind_optics(py::module_& m) {
    py::class_<PupilGrid>(m, "PupilGrid", "A pupil-plane grid: `pixels_across` samples across the pupil of `diameter_m`, in an array of `size`.")
        .def(py::init<int, double, int>(), py::arg("pixels_across"), py::arg("diameter_m"), py::arg("size") = 0)
        .def_property_readonly("pixels_across", &PupilGrid::pixels_across)
        .def_property_readonly("size", &PupilGrid::size)
        .def_property_readonly("diameter_m", &PupilGrid::diameter_m)
        .def_property_readonly("pixel_size", &PupilGrid::pixel_size, "sample spacing in pupil diameters")
        .def("x", &PupilGrid::x, "x coordinate of every sample, in pupil diameters (a new array)")
        .def("y", &PupilGrid::y, "y coordinate of every sample, in pupil diameters (a new array)")
        .def("__repr__", [](const PupilGrid& g) {
            return "PupilGrid(pixels_across=" + std::to_string(g.pixels_across()) + ", size=" + std::to_string(g.size()) + ")";
        });

    py::class_<FocalGrid>(m, "FocalGrid", "A focal-plane grid in λ/D: rows × cols pixels at pixels_per_lambda_d, centred at (center_x, center_y).")
        .def(py::init<double, int, int, double, double>(), py::arg("pixels_per_lambda_d"), py::arg("rows"), py::arg("cols"),
             py::arg("center_x") = 0.0, py::arg("center_y") = 0.0)
        .def(py::init<double, int>(), py::arg("pixels_per_lambda_d"), py::arg("size"))
        .def_property_readonly("rows", &FocalGrid::rows)
        .def_property_readonly("cols", &FocalGrid::cols)
        .def_property_readonly("pixels_per_lambda_d", &FocalGrid::pixels_per_lambda_d)
        .def_property_readonly("center_x", &FocalGrid::center_x)
        .def_property_readonly("center_y", &FocalGrid::center_y)
        .def("x", &FocalGrid::x, "x (column) coordinate of every pixel in λ/D (a new array)")
        .def("y", &FocalGrid::y, "y (row) coordinate of every pixel in λ/D (a new array)")
        .def("radius", &FocalGrid::radius, "distance of every pixel from the star in λ/D (a new array)")
        .def(py::self == py::self)
        .def("__repr__", [](const FocalGrid& g) {
            return "FocalGrid(pixels_per_lambda_d=" + std::to_string(g.pixels_per_lambda_d()) + ", rows=" + std::to_string(g.rows()) +
                   ", cols=" + std::to_string(g.cols()) + ")";
        });

    py::class_<Region>(m, "Region", "A set of pixels of a focal grid (the dark hole): a bool map, row = y, column = x.")
        .def(py::init([](const FocalGrid& grid, const py::object& map) { return Region(grid, to_bool_map(map, "Region map", grid.rows(), grid.cols())); }),
             py::arg("grid"), py::arg("map"))
        .def_property_readonly("grid", &Region::grid)
        .def_property_readonly("map", &Region::map, "the membership map (a read-only view)")
        .def_property_readonly("count", &Region::count, "the number of pixels")
        .def("indices", &Region::indices, "column-major linear indices of the pixels: the order of every vector over the region")
        .def("on", &Region::on, py::arg("grid"), "the same pixels on another grid of the same shape")
        .def("__repr__", [](const Region& r) {
            return repr_of("Region", {{"pixels", repr_value(r.count())}, {"rows", repr_value(r.grid().rows())}, {"cols", repr_value(r.grid().cols())}});
        });

    m.def("half_dark_hole", [](const FocalGrid& grid, const std::string& side, double inner_edge, double depth, double width) {
        return half_dark_hole(grid, side_named(side), inner_edge, depth, width);
    }, py::arg("grid"), py::arg("side") = "bottom", py::arg("inner_edge") = 2.85, py::arg("depth") = 13.0, py::arg("width") = 31.0,
          "The paper's half dark hole: a depth × width λ/D rectangle on one side of the star, inner_edge λ/D from it.");
    m.def("full_dark_hole", &full_dark_hole, py::arg("grid"), py::arg("side") = 31.0, "A square of side λ/D centred on the star.");
    m.def("annulus", &annulus, py::arg("grid"), py::arg("inner"), py::arg("outer"), "Pixels from inner (included) to outer λ/D from the star.");

    m.def("circular_aperture", &circular_aperture, py::arg("grid"), py::arg("diameter") = 1.0, py::arg("center_x") = 0.0,
          py::arg("center_y") = 0.0, "A circular pupil (diameter in pupil diameters), anti-aliased at its edge.");
    m.def("vlt_pupil", [](const PupilGrid& grid) { return vlt_pupil(grid); }, py::arg("grid"),
          "The VLT's UT pupil: 14 % central obstruction and four spiders.");
    m.def("lyot_stop", [](const PupilGrid& grid, double outer, double obstruction, double spider_width) {
        return lyot_stop(grid, {.outer_diameter = outer, .obstruction_diameter = obstruction, .spider_width = spider_width});
    }, py::arg("grid"), py::arg("outer_diameter") = 0.96, py::arg("obstruction_diameter") = 0.20, py::arg("spider_width") = 0.025,
          "A Lyot stop: undersized outer edge, central obstruction and spiders along the VLT's, in pupil diameters.");
    m.def("aplc_apodizer", [](const py::object& pupil, const PupilGrid& grid, double fpm_radius_lambda_d, int iterations) {
        const Image p = to_image(pupil, "aplc_apodizer pupil", grid.size(), grid.size());
        py::gil_scoped_release release;
        return aplc_apodizer(p, grid, OpaqueDisk(fpm_radius_lambda_d), {.iterations = iterations}).transmission;
    }, py::arg("pupil"), py::arg("grid"), py::arg("fpm_radius_lambda_d"), py::arg("iterations") = 1,
          "An APLC apodizer for an opaque mask of that radius (power iterations of the prolate problem).");

    py::class_<Aberrations>(m, "Aberrations", "Entrance-pupil log-amplitude α and phase β (radians at the model's wavelength); empty maps are none.")
        .def(py::init(&make_aberrations), py::arg("log_amplitude") = py::none(), py::arg("phase") = py::none())
        .def_readonly("log_amplitude", &Aberrations::log_amplitude)
        .def_readonly("phase", &Aberrations::phase)
        .def("__repr__", [](const Aberrations& a) {
            const auto rms = [](const Image& map) { return map.size() ? repr_value(std::sqrt(map.square().mean())) : std::string("None"); };
            return repr_of("Aberrations", {{"phase_rms", rms(a.phase)}, {"log_amplitude_rms", rms(a.log_amplitude)}});
        });

    py::class_<DmGeometry>(m, "DmGeometry", "A DM's actuator grid: actuators across, pitch (pupil diameters), Gaussian coupling, dead actuators.")
        .def(py::init([](int across, double pitch, double coupling, double support_radius, double active_margin, const std::vector<int>& dead) {
            DmGeometry g{.actuators_across = across, .pitch = pitch, .coupling = coupling, .support_radius = support_radius, .active_margin = active_margin};
            for (int index : dead) g.dead.push_back({index, 0.0});
            return g;
        }), py::arg("actuators_across") = 41, py::arg("pitch") = 1.0 / 40.0, py::arg("coupling") = 0.3, py::arg("support_radius") = 3.0,
             py::arg("active_margin") = 1.05, py::arg("dead") = std::vector<int>{})
        .def_readonly("actuators_across", &DmGeometry::actuators_across)
        .def_readonly("pitch", &DmGeometry::pitch)
        .def_readonly("coupling", &DmGeometry::coupling)
        .def("__repr__", [](const DmGeometry& g) {
            return repr_of("DmGeometry", {{"actuators_across", repr_value(g.actuators_across)}, {"pitch", repr_value(g.pitch)},
                                          {"coupling", repr_value(g.coupling)}});
        });

    py::class_<DeformableMirror>(m, "DeformableMirror", "A DM: actuators on a square grid, Gaussian influence functions.")
        .def(py::init([](const PupilGrid& grid, const DmGeometry& geometry) {
            py::gil_scoped_release release;
            return DeformableMirror(grid, geometry);
        }), py::arg("pupil_grid"), py::arg("geometry") = DmGeometry{}, "a DM of `geometry` sampled on the pupil grid")
        .def_property_readonly("actuator_count", &DeformableMirror::actuator_count)
        .def_property_readonly("actuators_across", &DeformableMirror::actuators_across)
        .def_property_readonly("active_actuators", &DeformableMirror::active_actuators)
        .def("surface", [](const DeformableMirror& dm, const py::object& command) {
            return dm.surface(to_vector(command, "DeformableMirror.surface command", dm.actuator_count()));
        }, py::arg("command"), "the surface height (m) on the pupil grid for a command of heights (m)")
        .def("__repr__", [](const DeformableMirror& dm) {
            return repr_of("DeformableMirror", {{"actuators_across", repr_value(dm.actuators_across())}, {"actuator_count", repr_value(dm.actuator_count())},
                                                {"active_actuators", repr_value(dm.active_actuators().size())}});
        });

    py::class_<PlacedDm>(m, "PlacedDm", "A DM and the distance (m) of its plane from the pupil along the beam: 0 in the pupil, negative before it.")
        .def(py::init([](const DeformableMirror& dm, double distance_m) { return PlacedDm{dm, distance_m}; }), py::arg("dm"), py::arg("distance_m") = 0.0)
        .def_readonly("dm", &PlacedDm::dm)
        .def_readonly("distance_m", &PlacedDm::distance_m)
        .def("__repr__", [](const PlacedDm& p) {
            return repr_of("PlacedDm", {{"actuators_across", repr_value(p.dm.actuators_across())}, {"distance_m", repr_value(p.distance_m)}});
        });

    py::class_<Model> optical_model(m, "OpticalModel", "The Lyot/APLC bench (an opaque focal-plane mask) with its DMs: the model the estimator and the controller use.");
    optical_model
        .def(py::init([](const PupilGrid& pupil_grid, const FocalGrid& detector, const py::object& entrance_amplitude, const py::object& lyot,
                         double fpm_radius_lambda_d, const DmGeometry& dm, double wavelength_m) {
            const Image amplitude = to_image(entrance_amplitude, "OpticalModel entrance_amplitude", pupil_grid.size(), pupil_grid.size());
            const Image stop = to_image(lyot, "OpticalModel lyot_stop", pupil_grid.size(), pupil_grid.size());
            py::gil_scoped_release release;
            return Model(LyotCoronagraph(pupil_grid, detector, OpaqueDisk(fpm_radius_lambda_d), stop), amplitude, DeformableMirror(pupil_grid, dm),
                         wavelength_m);
        }), py::arg("pupil_grid"), py::arg("detector"), py::arg("entrance_amplitude"), py::arg("lyot_stop"), py::arg("fpm_radius_lambda_d"),
             py::arg("dm") = DmGeometry{}, py::arg("wavelength_m") = sphere::wavelength_m,
             "A Lyot/APLC bench from maps: entrance amplitude (pupil × apodizer) and Lyot stop on the pupil grid, an opaque mask of that radius, a DM in the pupil.")
        .def(py::init([](const PupilGrid& pupil_grid, const FocalGrid& detector, const py::object& pupil, const py::object& apodizer, const py::object& lyot,
                         double fpm_radius_lambda_d, const std::vector<PlacedDm>& dms, double beam_diameter_m, double wavelength_m) {
            const auto n = pupil_grid.size();
            const Image p = to_image(pupil, "OpticalModel pupil", n, n), a = to_image(apodizer, "OpticalModel apodizer", n, n);
            const Image stop = to_image(lyot, "OpticalModel lyot_stop", n, n);
            py::gil_scoped_release release;
            return Model(LyotCoronagraph(pupil_grid, detector, OpaqueDisk(fpm_radius_lambda_d), stop), p, a, dms, beam_diameter_m, wavelength_m);
        }), py::arg("pupil_grid"), py::arg("detector"), py::arg("pupil"), py::arg("apodizer"), py::arg("lyot_stop"), py::arg("fpm_radius_lambda_d"),
             py::arg("dms"), py::arg("beam_diameter_m"), py::arg("wavelength_m") = sphere::wavelength_m,
             "A Lyot/APLC bench with DMs in and out of the pupil (in command order; Fresnel propagation between their planes on a beam "
             "`beam_diameter_m` wide), the apodizer after them.");
    bind_model_methods(optical_model, "OpticalModel");

    py::class_<VortexMask>(m, "VortexMask", "A vortex phase mask of topological `charge` (exp(i·charge·θ)); ideal and achromatic.")
        .def(py::init<int>(), py::arg("charge") = 2)
        .def_property_readonly("charge", &VortexMask::charge)
        .def("__repr__", [](const VortexMask& v) { return repr_of("VortexMask", {{"charge", repr_value(v.charge())}}); });
    py::class_<FourQuadrantMask>(m, "FourQuadrantMask", "The four-quadrant phase mask (Rouan et al. 2000): π in the quadrants where x·y < 0.")
        .def(py::init<>())
        .def("__repr__", [](const FourQuadrantMask&) { return std::string("FourQuadrantMask()"); });
    py::class_<PhaseMaskModel> phase_mask_model(m, "PhaseMaskModel",
                                                "A phase-mask coronagraph (a VortexMask or a FourQuadrantMask, then a Lyot stop) with its DMs: the "
                                                "same estimator, Jacobian and loop as OpticalModel's.");
    phase_mask_model
        .def(py::init([](const PupilGrid& pupil_grid, const FocalGrid& detector, const py::object& entrance_amplitude, const py::object& lyot,
                         const py::object& fpm, const DmGeometry& dm, double wavelength_m) {
            const Image amplitude = to_image(entrance_amplitude, "PhaseMaskModel entrance_amplitude", pupil_grid.size(), pupil_grid.size());
            const Image stop = to_image(lyot, "PhaseMaskModel lyot_stop", pupil_grid.size(), pupil_grid.size());
            const AnyPhaseMask mask = phase_mask_from(fpm);
            py::gil_scoped_release release;
            return PhaseMaskModel(PhaseMask(pupil_grid, detector, mask, stop), amplitude, DeformableMirror(pupil_grid, dm), wavelength_m);
        }), py::arg("pupil_grid"), py::arg("detector"), py::arg("entrance_amplitude"), py::arg("lyot_stop"), py::arg("fpm"),
             py::arg("dm") = DmGeometry{}, py::arg("wavelength_m") = sphere::wavelength_m,
             "A phase-mask bench from maps: entrance amplitude and Lyot stop on the pupil grid, the mask `fpm`, a DM in the pupil.")
        .def(py::init([](const PupilGrid& pupil_grid, const FocalGrid& detector, const py::object& pupil, const py::object& apodizer, const py::object& lyot,
                         const py::object& fpm, const std::vector<PlacedDm>& dms, double beam_diameter_m, double wavelength_m) {
            const auto n = pupil_grid.size();
            const Image p = to_image(pupil, "PhaseMaskModel pupil", n, n), a = to_image(apodizer, "PhaseMaskModel apodizer", n, n);
            const Image stop = to_image(lyot, "PhaseMaskModel lyot_stop", n, n);
            const AnyPhaseMask mask = phase_mask_from(fpm);
            py::gil_scoped_release release;
            return PhaseMaskModel(PhaseMask(pupil_grid, detector, mask, stop), p, a, dms, beam_diameter_m, wavelength_m);
        }), py::arg("pupil_grid"), py::arg("detector"), py::arg("pupil"), py::arg("apodizer"), py::arg("lyot_stop"), py::arg("fpm"), py::arg("dms"),
             py::arg("beam_diameter_m"), py::arg("wavelength_m") = sphere::wavelength_m,
             "A phase-mask bench with DMs in and out of the pupil (as OpticalModel's), the apodizer after them.")
        .def_property_readonly("fpm", [](const PhaseMaskModel& model) -> std::variant<VortexMask, FourQuadrantMask> {
            if (const VortexMask* v = model.coronagraph().fpm().vortex()) return *v;
            return FourQuadrantMask{};
        }, "the focal-plane mask");
    bind_model_methods(phase_mask_model, "PhaseMaskModel");

    py::class_<PlacedModel> placed_model(m, "PlacedDetectorModel",
                                         "The Lyot/APLC bench imaged on a detector that is shifted, scaled and turned (on_placed_detector): the "
                                         "truth of a simulated bench whose camera is not where the model's grid is.");
    bind_model_methods(placed_model, "PlacedDetectorModel");  // its placement and on_placed_detector: with the registration

    py::class_<NoiseOptions>(m, "NoiseOptions", "Photon, read and background noise of a simulated camera (0 photons: noiseless).")
        .def(py::init([](double photons, double exposure, double read, double background, std::uint64_t seed) {
            return NoiseOptions{photons, exposure, read, background, seed};
        }), py::arg("peak_photons_per_second") = 0.0, py::arg("exposure_s") = 0.83, py::arg("read_noise_e") = 0.0,
             py::arg("background_e_per_s") = 0.0, py::arg("seed") = 1)
        .def_readwrite("peak_photons_per_second", &NoiseOptions::peak_photons_per_second)
        .def_readwrite("exposure_s", &NoiseOptions::exposure_s)
        .def_readwrite("read_noise_e", &NoiseOptions::read_noise_e)
        .def_readwrite("background_e_per_s", &NoiseOptions::background_e_per_s)
        .def_readwrite("seed", &NoiseOptions::seed)
        .def("__repr__", [](const NoiseOptions& o) {
            return repr_of("NoiseOptions", {{"peak_photons_per_second", repr_value(o.peak_photons_per_second)}, {"exposure_s", repr_value(o.exposure_s)},
                                            {"read_noise_e", repr_value(o.read_noise_e)}, {"background_e_per_s", repr_value(o.background_e_per_s)},
                                            {"seed", repr_value(o.seed)}});
        });

    py::class_<AnySimulated>(m, "SimulatedInstrument", "The true bench in simulation: images of `truth` with noise.")
        .def(py::init(&simulated_of<LyotCoronagraph>), py::arg("truth"), py::arg("noise") = NoiseOptions{})
        .def(py::init(&simulated_of<PhaseMask>), py::arg("truth"), py::arg("noise") = NoiseOptions{})
        .def(py::init(&simulated_of<PlacedDetector<LyotCoronagraph>>), py::arg("truth"), py::arg("noise") = NoiseOptions{})
        .def("image", [](AnySimulated& s, const py::object& command) {
            return std::visit([&](auto& sim) {
                const Vector c = to_vector(command, "SimulatedInstrument.image command", sim.truth().actuator_count());
                py::gil_scoped_release release;
                return sim.image(c);
            }, s.instrument);
        }, py::arg("command"), "applies the command and takes an image (normalised intensity, a new array)")
        .def("true_field", [](const AnySimulated& s, const py::object& command) {
            return std::visit([&](const auto& sim) {
                const Vector c = to_vector(command, "SimulatedInstrument.true_field command", sim.truth().actuator_count());
                py::gil_scoped_release release;
                return sim.true_field(c);
            }, s.instrument);
        }, py::arg("command"))
        .def_property_readonly("focal_grid", [](const AnySimulated& s) { return std::visit([](const auto& sim) { return sim.focal_grid(); }, s.instrument); },
                               "the detector grid")
        .def_property_readonly("truth", [](const AnySimulated& s) -> std::variant<const Model*, const PhaseMaskModel*, const PlacedModel*> {
            return std::visit([](const auto& sim) -> std::variant<const Model*, const PhaseMaskModel*, const PlacedModel*> { return &sim.truth(); },
                              s.instrument);
        }, py::return_value_policy::reference_internal, "the bench's true model (an OpticalModel, a PhaseMaskModel or a PlacedDetectorModel)")
        .def_property_readonly("images_taken", [](const AnySimulated& s) { return std::visit([](const auto& sim) { return sim.images_taken(); }, s.instrument); })
        .def("resume_after", [](AnySimulated& s, long images) { std::visit([&](auto& sim) { sim.resume_after(images); }, s.instrument); },
             py::arg("images"), "continues the noise and the count as if `images` exposures had been taken (a resumed run)")
        .def("__repr__", [](const AnySimulated& s) {
            return std::visit([](const auto& sim) {
                return repr_of("SimulatedInstrument", {{"rows", repr_value(sim.focal_grid().rows())}, {"cols", repr_value(sim.focal_grid().cols())},
                                                       {"images_taken", repr_value(sim.images_taken())}});
            }, s.instrument);
        });
    py::module_ sphere_m = m.def_submodule("sphere", "VLT/SPHERE's numbers (Potier et al. 2020) and a bench built from them.");
    sphere_m.attr("wavelength_m") = sphere::wavelength_m;
    sphere_m.attr("diameter_m") = sphere::diameter_m;
    sphere_m.attr("probe_height_m") = sphere::probe_height_m;
    sphere_m.attr("loop_gain") = sphere::loop_gain;
    sphere_m.attr("modes_half_dark_hole") = sphere::modes_half_dark_hole;
    sphere_m.attr("modes_full_dark_hole") = sphere::modes_full_dark_hole;
    sphere_m.attr("exposure_s") = sphere::exposure_s;
    sphere_m.attr("fpm_radius_lambda_d") = sphere::fpm_radius_lambda_d();
    py::class_<sphere::Bench>(sphere_m, "Bench", "The SPHERE bench's sampled parts: grids, pupil, apodizer, Lyot stop, FPM, DM.")
        .def_readonly("pupil_grid", &sphere::Bench::pupil_grid)
        .def_readonly("detector", &sphere::Bench::detector)
        .def_readonly("pupil", &sphere::Bench::pupil)
        .def_readonly("apodizer", &sphere::Bench::apodizer)
        .def_readonly("lyot_stop", &sphere::Bench::lyot_stop)
        .def("aplc_model", &sphere::Bench::aplc_model, "the APLC model with the HODM in the pupil, no aberrations")
        .def("two_dm_model", &sphere::Bench::two_dm_model, py::arg("distance_m") = sphere::second_dm_distance_m,
             py::arg("beam_diameter_m") = sphere::second_dm_beam_diameter_m,
             "the APLC model with the HODM in the pupil and a second DM of its geometry `distance_m` from it (negative: before it)")
        .def("__repr__", [](const sphere::Bench& b) {
            return repr_of("sphere.Bench", {{"pupil_pixels", repr_value(b.pupil_grid.pixels_across())}, {"detector_pixels", repr_value(b.detector.rows())}});
        });
    sphere_m.def("bench", [](const std::string& source, int pupil_pixels, int detector_pixels, int apodizer_iterations, bool dead_actuators) {
        if (source != "internal" && source != "on_sky") detail::fail("sphere.bench source", "\"internal\" or \"on_sky\"", "\"", source, "\"");
        py::gil_scoped_release release;
        return sphere::bench({.source = source == "internal" ? sphere::Source::internal : sphere::Source::on_sky,
                              .pupil_pixels = pupil_pixels,
                              .detector_pixels = detector_pixels,
                              .apodizer_iterations = apodizer_iterations,
                              .dead_actuators = dead_actuators});
    }, py::arg("source") = "internal", py::arg("pupil_pixels") = 256, py::arg("detector_pixels") = 128, py::arg("apodizer_iterations") = 1,
                  py::arg("dead_actuators") = true, "The SPHERE bench: internal source (circular pupil) or on sky (the VLT pupil).");
    sphere_m.def("paper_aberrations", &sphere::paper_aberrations, py::arg("bench"), py::arg("seed") = 1,
                 "The paper's 70 nm rms phase and 8 % amplitude aberrations, drawn with `seed`.");

    py::class_<ContrastCurve>(m, "ContrastCurve", "Per annulus of separation: mean and azimuthal standard deviation (the 1σ contrast).")
        .def_readonly("separation_lambda_d", &ContrastCurve::separation_lambda_d)
        .def_readonly("mean", &ContrastCurve::mean)
        .def_readonly("sigma", &ContrastCurve::sigma)
        .def_readonly("pixels", &ContrastCurve::pixels)
        .def("separation_mas", &ContrastCurve::separation_mas, py::arg("mas_per_lambda_d"))
        .def("__repr__", [](const ContrastCurve& c) {
            return repr_of("ContrastCurve", {{"annuli", repr_value(c.mean.size())},
                                             {"from_lambda_d", c.separation_lambda_d.empty() ? "None" : repr_value(c.separation_lambda_d.front())},
                                             {"to_lambda_d", c.separation_lambda_d.empty() ? "None" : repr_value(c.separation_lambda_d.back())}});
        });
    m.def("mean_normalized_intensity", [](const py::object& image, const Region& region) {
        return mean_normalized_intensity(to_image(image, "mean_normalized_intensity image", region.grid().rows(), region.grid().cols()), region);
    }, py::arg("image"), py::arg("region"));
    m.def("contrast_curve", [](const py::object& image, const Region& region, double width, int min_pixels) {
        return contrast_curve(to_image(image, "contrast_curve image", region.grid().rows(), region.grid().cols()), region, width, min_pixels);
    }, py::arg("image"), py::arg("region"), py::arg("width_lambda_d") = 1.0, py::arg("min_pixels") = 4);

    m.def("read_fits_image", [](const std::filesystem::path& path) { return read_fits_image(path); }, py::arg("path"),
          "The first image of a FITS file (row = y, column = x).");
    m.def("write_fits", [](const std::filesystem::path& path, const py::object& image, const py::dict& header) {
        if (py::isinstance<py::list>(image) || py::isinstance<py::tuple>(image)) {
            std::vector<Image> planes;
            for (const py::handle& plane : image) planes.push_back(to_image(plane, "write_fits image"));
            write_fits(path, planes, header_from(header));
        } else {
            write_fits(path, to_image(image, "write_fits image"), header_from(header));
        }
    }, py::arg("path"), py::arg("image"), py::arg("header") = py::dict(),
          "Writes an image (or a list of planes, a cube) with header keywords, atomically: no half-written file.");
}

}  // namespace darkhole::python
