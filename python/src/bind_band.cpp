// Light over a band for Python: the band and its sub-bands, the bench seen over it (`PolychromaticModel`), its
// simulated cameras (one, or one per sub-band) in `bind_band`; pair-wise probing per sub-band or broadband, and the
// stacked Jacobian in `bind_band_estimation`, once the options and the Jacobian they use are bound.

#include "convert.hpp"

namespace darkhole::python {

namespace {

BandCamera camera_named(const std::string& camera) {
    if (camera == "per_sub_band") return BandCamera::per_sub_band;
    if (camera == "broadband") return BandCamera::broadband;
    detail::fail("BroadbandInstrument camera", "\"per_sub_band\" or \"broadband\"", "\"", camera, "\"");
}

std::vector<Vector> probes_from(const py::list& probes, const Polychromatic& model, const std::string& name) {
    std::vector<Vector> out;
    for (const auto& probe : probes) out.push_back(to_vector(probe, name + " probes", model.reference().actuator_count()));
    return out;
}

}  // namespace

void bind_band(py::module_& m) {
    py::class_<Band>(m, "Band", "Light over a band: sub-bands in order of wavelength, each sampled at wavelengths with weights that sum to 1 over the band.")
        .def_static("monochromatic", &Band::monochromatic, py::arg("wavelength_m"), "light of one wavelength")
        .def_static("uniform", [](double center_m, double fractional_width, int sub_bands, int samples_per_sub_band) {
            return Band::uniform(center_m, fractional_width, sub_bands, samples_per_sub_band);
        }, py::arg("center_m"), py::arg("fractional_width"), py::arg("sub_bands") = 1, py::arg("samples_per_sub_band") = 1,
                    "the band split into equal sub-bands, each sampled at the centres of equal slices (a flat spectrum)")
        .def_static("with_wavelengths", [](double center_m, double fractional_width, int sub_bands, int wavelengths) {
            return Band::with_wavelengths(center_m, fractional_width, sub_bands, wavelengths);
        }, py::arg("center_m"), py::arg("fractional_width"), py::arg("sub_bands"), py::arg("wavelengths"),
                    "the band sampled at `wavelengths` equal slices, each in the sub-band it falls in (as [optics] wavelengths)")
        .def_property_readonly("sub_band_count", [](const Band& b) { return b.sub_bands().size(); }, "the number of sub-bands")
        .def_property_readonly("centers_m", [](const Band& b) {
            std::vector<double> out;
            for (const SubBand& s : b.sub_bands()) out.push_back(s.center_m);
            return out;
        }, "each sub-band's modelled wavelength, shortest first")
        .def_property_readonly("weights", [](const Band& b) {
            std::vector<double> out;
            for (const SubBand& s : b.sub_bands()) out.push_back(s.weight());
            return out;
        }, "each sub-band's share of the band's light")
        .def_property_readonly("wavelengths_m", [](const Band& b) {
            std::vector<double> out;
            for (const SubBand& s : b.sub_bands())
                for (const SpectralSample& w : s.samples) out.push_back(w.wavelength_m);
            return out;
        }, "every sampled wavelength, shortest first")
        .def_property_readonly("mean_wavelength_m", &Band::mean_wavelength_m, "the light's mean wavelength")
        .def_property_readonly("sample_count", &Band::sample_count, "wavelengths in the whole band")
        .def("__repr__", [](const Band& b) {
            return repr_of("Band", {{"sub_bands", repr_value(b.sub_bands().size())}, {"wavelengths", repr_value(b.sample_count())},
                                    {"mean_wavelength_m", repr_value(b.mean_wavelength_m())}});
        });
    m.def("sub_band_weights", [](const Band& band, std::vector<double> weights) { return sub_band_weights(band, std::move(weights)); },
          py::arg("band"), py::arg("weights") = std::vector<double>{},
          "The sub-bands' weights in control: `weights` if given, else each sub-band's share of the light; normalised to sum to 1.");

    py::class_<Polychromatic>(m, "PolychromaticModel",
                              "A bench seen over a band: one OpticalModel per wavelength from one reference model, images summed by the spectrum, and "
                              "a model per sub-band at its centre (what the estimator and the controller linearise).")
        .def(py::init([](const Model& reference, const Band& band) {
            py::gil_scoped_release release;
            return Polychromatic(reference, band);
        }), py::arg("reference"), py::arg("band"))
        .def_property_readonly("band", &Polychromatic::band)
        .def_property_readonly("reference", &Polychromatic::reference, "the model at the band's reference wavelength")
        .def_property_readonly("sub_band_count", &Polychromatic::sub_band_count)
        .def_property_readonly("focal_grid", &Polychromatic::focal_grid, "the detector's pixels (the same at every wavelength)")
        .def("sub_band_model", &Polychromatic::sub_band_model, py::arg("b"), py::return_value_policy::reference_internal,
             "the model of sub-band `b` at its centre wavelength")
        .def("flat_command", &Polychromatic::flat_command, "a command of zeros")
        .def("normalized_intensity", [](const Polychromatic& model, const py::object& command) {
            const Vector c = to_vector(command, "PolychromaticModel.normalized_intensity command", model.reference().actuator_count());
            py::gil_scoped_release release;
            return model.normalized_intensity(c);
        }, py::arg("command"), "the band's normalised image: every wavelength's weighted by the spectrum")
        .def("sub_band_intensities", [](const Polychromatic& model, const py::object& command) {
            const Vector c = to_vector(command, "PolychromaticModel.sub_band_intensities command", model.reference().actuator_count());
            std::vector<Image> images;
            {
                py::gil_scoped_release release;
                images = model.sub_band_intensities(c);
            }
            return to_cube(images);
        }, py::arg("command"), "every sub-band's normalised image: a (sub-bands, rows, columns) cube")
        .def("with_aberrations", [](const Polychromatic& model, const Aberrations& a) {
            py::gil_scoped_release release;
            return model.with_aberrations(a);
        }, py::arg("aberrations"), "the same bench over the same band with other aberrations (given at the reference wavelength)")
        .def("__repr__", [](const Polychromatic& model) {
            return repr_of("PolychromaticModel", {{"sub_bands", repr_value(model.sub_band_count())}, {"wavelengths", repr_value(model.band().sample_count())},
                                                  {"actuator_count", repr_value(model.reference().actuator_count())}});
        });

    py::class_<Broadband>(m, "BroadbandInstrument",
                          "The true bench over a band, in normalised intensity: one camera over the whole band (camera=\"broadband\") or one per "
                          "sub-band (\"per_sub_band\": dual-band imaging, an IFS), each with its noise.")
        .def(py::init([](const Polychromatic& truth, const std::string& camera, const NoiseOptions& noise) {
            return Broadband(truth, camera_named(camera), noise);
        }), py::arg("truth"), py::arg("camera") = "per_sub_band", py::arg("noise") = NoiseOptions{})
        .def("image", [](Broadband& b, const py::object& command) -> py::array {
            const Vector c = to_vector(command, "BroadbandInstrument.image command", b.truth().reference().actuator_count());
            std::vector<Image> images;
            {
                py::gil_scoped_release release;
                images = b.images(c);
            }
            if (b.camera() == BandCamera::broadband) return py::cast(images.front());
            return to_cube(images);
        }, py::arg("command"), "one exposure: the broadband camera's 2-D image, or a (sub-bands, rows, columns) cube from a camera per sub-band")
        .def("band_image", [](Broadband& b, const py::object& command) {
            const Vector c = to_vector(command, "BroadbandInstrument.band_image command", b.truth().reference().actuator_count());
            py::gil_scoped_release release;
            return b.image(c);
        }, py::arg("command"), "one exposure's image of the whole band's light (the sub-band cameras' weighted by their light)")
        .def("true_image", [](const Broadband& b, const py::object& command) {
            const Vector c = to_vector(command, "BroadbandInstrument.true_image command", b.truth().reference().actuator_count());
            py::gil_scoped_release release;
            return b.true_image(c);
        }, py::arg("command"), "the noise-free image of the whole band (simulation only)")
        .def("true_field", [](const Broadband& b, const py::object& command, std::size_t sub_band) {
            const Vector c = to_vector(command, "BroadbandInstrument.true_field command", b.truth().reference().actuator_count());
            detail::require(sub_band < b.truth().sub_band_count(), "BroadbandInstrument.true_field sub_band", "an index below the number of sub-bands", sub_band);
            py::gil_scoped_release release;
            return b.true_field(c, sub_band);
        }, py::arg("command"), py::arg("sub_band"), "the true field of a sub-band at its centre wavelength (simulation only)")
        .def_property_readonly("focal_grid", &Broadband::focal_grid)
        .def_property_readonly("truth", &Broadband::truth)
        .def_property_readonly("camera", [](const Broadband& b) { return b.camera() == BandCamera::broadband ? "broadband" : "per_sub_band"; })
        .def_property_readonly("images_taken", &Broadband::images_taken)
        .def("resume_after", &Broadband::resume_after, py::arg("images"), "continues as if `images` exposures had been taken")
        .def("__repr__", [](const Broadband& b) {
            return repr_of("BroadbandInstrument", {{"camera", repr_value(b.camera() == BandCamera::broadband ? "broadband" : "per_sub_band")},
                                                   {"sub_bands", repr_value(b.truth().sub_band_count())}, {"images_taken", repr_value(b.images_taken())}});
        });

}

void bind_band_estimation(py::module_& m) {
    py::class_<BandPairwise>(m, "BandPairwiseEstimator",
                             "Pair-wise probing in every sub-band from one set of ± probe exposures of a camera per sub-band; the estimate runs "
                             "sub-band by sub-band over the dark hole, each times the square root of its weight (as band_jacobian's rows).")
        .def(py::init([](const Polychromatic& model, const Region& dark_hole, const py::list& probes, const PairwiseOptions& options,
                         std::vector<double> weights) {
            std::vector<Vector> p = probes_from(probes, model, "BandPairwiseEstimator");
            py::gil_scoped_release release;
            return BandPairwise(model, dark_hole, std::move(p), options, std::move(weights));
        }), py::arg("model"), py::arg("dark_hole"), py::arg("probes"), py::arg("options") = PairwiseOptions{},
             py::arg("weights") = std::vector<double>{})
        .def(py::init([](const Polychromatic& model, const Region& dark_hole, const std::vector<Registration>& registrations, const py::list& probes,
                         const PairwiseOptions& options, std::vector<double> weights) {
            std::vector<Vector> p = probes_from(probes, model, "BandPairwiseEstimator");
            py::gil_scoped_release release;
            return BandPairwise(model, dark_hole, registrations, std::move(p), options, std::move(weights));
        }), py::arg("model"), py::arg("dark_hole"), py::arg("registrations"), py::arg("probes"), py::arg("options") = PairwiseOptions{},
             py::arg("weights") = std::vector<double>{},
             "on a placed detector: each sub-band's model through its registration (sub_band_registrations); dark_hole on the placed detector's grid")
        .def("estimate", [](BandPairwise& e, const py::object& instrument, const py::object& command) {
            AnyInstrument inst(instrument, std::vector<double>(e.sub_band_count(), 1.0 / static_cast<double>(e.sub_band_count())));
            const Vector c = to_vector(command, "BandPairwiseEstimator.estimate command");
            py::gil_scoped_release release;
            return e.estimate(inst, c);
        }, py::arg("instrument"), py::arg("command"), "takes the ± probe exposures (a cube each) and estimates every sub-band")
        .def("relinearize", [](BandPairwise& e, const py::object& command) { e.relinearize(to_vector(command, "BandPairwiseEstimator.relinearize command")); },
             py::arg("command"))
        .def("sub_band", [](const BandPairwise& e, std::size_t b) { return AnyPairwise{e.sub_band(b)}; }, py::arg("b"),
             "the estimator of sub-band `b` (a copy)")
        .def_property_readonly("usable", &BandPairwise::usable, "per sub-band pixel: is its probe matrix well conditioned")
        .def_property_readonly("dark_hole", &BandPairwise::dark_hole)
        .def_property_readonly("weights", &BandPairwise::weights)
        .def_property_readonly("sub_band_count", &BandPairwise::sub_band_count)
        .def_property_readonly("probes", &BandPairwise::probes)
        .def_property_readonly("probe_scale", &BandPairwise::probe_scale, "the factor the given probes are scaled by (1 unless adaptive)")
        .def("follow_intensity", &BandPairwise::follow_intensity, py::arg("mean_intensity"),
             "adaptive probes: one scale for every sub-band, from the band's mean and the sub-bands' probe intensities weighted by their light")
        .def("__repr__", [](const BandPairwise& e) {
            return repr_of("BandPairwiseEstimator", {{"sub_bands", repr_value(e.sub_band_count())}, {"probes", repr_value(e.probes().size())},
                                                     {"pixels", repr_value(e.dark_hole().count())}, {"usable", repr_value(e.usable().count())}});
        });

    py::class_<BroadbandPairwise>(m, "BroadbandPairwiseEstimator",
                                  "Broadband probing: one image per probe over the whole band (one camera), the probe model summed over the "
                                  "sub-bands by their light; the one field is given to every sub-band.")
        .def(py::init([](const Polychromatic& model, const Region& dark_hole, const py::list& probes, const PairwiseOptions& options,
                         std::vector<double> weights) {
            std::vector<Vector> p = probes_from(probes, model, "BroadbandPairwiseEstimator");
            py::gil_scoped_release release;
            return BroadbandPairwise(model, dark_hole, std::move(p), options, std::move(weights));
        }), py::arg("model"), py::arg("dark_hole"), py::arg("probes"), py::arg("options") = PairwiseOptions{},
             py::arg("weights") = std::vector<double>{})
        .def("estimate", [](BroadbandPairwise& e, const py::object& instrument, const py::object& command) {
            AnyInstrument inst(instrument);
            const Vector c = to_vector(command, "BroadbandPairwiseEstimator.estimate command");
            py::gil_scoped_release release;
            return e.estimate(inst, c);
        }, py::arg("instrument"), py::arg("command"), "takes the ± probe images of the whole band and estimates")
        .def_property_readonly("usable", &BroadbandPairwise::usable)
        .def_property_readonly("dark_hole", &BroadbandPairwise::dark_hole)
        .def_property_readonly("weights", &BroadbandPairwise::weights)
        .def_property_readonly("sub_band_count", &BroadbandPairwise::sub_band_count)
        .def_property_readonly("probes", &BroadbandPairwise::probes)
        .def("__repr__", [](const BroadbandPairwise& e) {
            return repr_of("BroadbandPairwiseEstimator", {{"sub_bands", repr_value(e.sub_band_count())}, {"probes", repr_value(e.probes().size())},
                                                          {"pixels", repr_value(e.dark_hole().count())}});
        });

    m.def("band_jacobian", [](const Polychromatic& model, const Region& dark_hole, const py::object& command, std::vector<double> weights) {
        const Vector c = to_vector(command, "band_jacobian command", model.reference().actuator_count());
        const std::vector<double> w = sub_band_weights(model.band(), std::move(weights));
        py::gil_scoped_release release;
        return band_jacobian(model, dark_hole, c, w);
    }, py::arg("model"), py::arg("dark_hole"), py::arg("command"), py::arg("weights") = std::vector<double>{},
          "The Jacobian over a band: each sub-band's at its centre, stacked sub-band by sub-band, each times the square root of its weight "
          "(the sub-bands' light if no weights are given).");
    m.def("band_jacobian", [](const Polychromatic& model, const std::vector<Registration>& registrations, const py::object& command, std::vector<double> weights) {
        const Vector c = to_vector(command, "band_jacobian command", model.reference().actuator_count());
        const std::vector<double> w = sub_band_weights(model.band(), std::move(weights));
        py::gil_scoped_release release;
        return band_jacobian(model, registrations, c, w);
    }, py::arg("model"), py::arg("registrations"), py::arg("command"), py::arg("weights") = std::vector<double>{},
          "The same on a placed detector: each sub-band's Jacobian resampled through its registration (sub_band_registrations).");
    m.def("sub_band_registrations", [](const Polychromatic& model, const DetectorPlacement& placement, const Region& dark_hole, int taps) {
        return sub_band_registrations(model, placement, dark_hole, taps);
    }, py::arg("model"), py::arg("placement"), py::arg("dark_hole"), py::arg("taps") = Registration::default_taps,
          "Each sub-band model's registration on one detector placed by `placement` (measured at the band's centre wavelength), "
          "`dark_hole` on placement.detector_grid(rows, cols): each sub-band sees the detector at its own sampling.");
}

}  // namespace darkhole::python
