// Probes, estimators, the Jacobian, EFC and the loop. The loop runs without the GIL; a Python instrument,
// observer or Jacobian function is called with it held, and its exceptions reach the caller unchanged.

#include "convert.hpp"

#include <variant>

namespace darkhole::python {

namespace {

/// EFC with either regularisation, chosen at run time.
struct AnyEfc {
    std::variant<Efc<TruncatedSvd>, Efc<Tikhonov>> efc;
};

/// `options` (or EfcOptions' defaults) with the keywords given as a shortcut taking precedence.
EfcOptions efc_options(const std::optional<EfcOptions>& options, std::optional<double> gain, std::optional<double> stroke_limit_m,
                       std::optional<double> step_limit_m, const py::object& pixel_weights, Eigen::Index rows, const char* who) {
    EfcOptions o = options.value_or(EfcOptions{});
    if (gain) o.gain = *gain;
    if (stroke_limit_m) o.stroke_limit_m = *stroke_limit_m;
    if (step_limit_m) o.step_limit_m = *step_limit_m;
    if (!pixel_weights.is_none()) o.pixel_weights = to_vector(pixel_weights, (std::string(who) + " pixel_weights").c_str(), rows);
    return o;
}

AnyEfc make_efc(const Jacobian& g, const py::object& regularization, const std::optional<EfcOptions>& options, std::optional<double> gain,
                std::optional<double> stroke_limit_m, std::optional<double> step_limit_m, const py::object& pixel_weights) {
    const EfcOptions o = efc_options(options, gain, stroke_limit_m, step_limit_m, pixel_weights, g.matrix.rows(), "Efc");
    if (py::isinstance<TruncatedSvd>(regularization)) return {Efc<TruncatedSvd>(g, regularization.cast<TruncatedSvd>(), o)};
    if (py::isinstance<Tikhonov>(regularization)) return {Efc<Tikhonov>(g, regularization.cast<Tikhonov>(), o)};
    detail::fail("Efc regularization", "a TruncatedSvd or a Tikhonov");
}

/// The calibration options' `patch_propagation` as Python names it (the configuration files' names).
std::string patches_name(CalibrationOptions::Patches p) { return std::string(name_of(patch_propagation_names, p)); }
CalibrationOptions::Patches patches_from(const std::string& name) {
    const auto p = enum_named<CalibrationOptions::Patches>(patch_propagation_names, name);
    if (!p) detail::fail("CalibrationOptions patch_propagation", "\"where_cheaper\", \"always\" or \"never\"", "\"", name, "\"");
    return *p;
}

using Adjoint = AdjointEfc<LyotCoronagraph>;

/// Calls `f(controller)` with the C++ controller behind `obj`.
template <class F>
decltype(auto) with_controller(const py::object& obj, F&& f) {
    if (py::isinstance<AnyEfc>(obj)) return std::visit(f, obj.cast<AnyEfc&>().efc);
    if (py::isinstance<Adjoint>(obj)) return f(obj.cast<Adjoint&>());
    detail::fail("controller", "an Efc or an AdjointEfc");
}

/// Calls `f(estimator)` with the C++ estimator behind `obj`.
template <class F>
decltype(auto) with_estimator(const py::object& obj, F&& f) {
    if (py::isinstance<AnyPairwise>(obj)) return std::visit(f, obj.cast<AnyPairwise&>().estimator);
    if (py::isinstance<PerfectEstimator>(obj)) return f(obj.cast<PerfectEstimator&>());
    if (py::isinstance<BandPairwise>(obj)) return f(obj.cast<BandPairwise&>());
    if (py::isinstance<BroadbandPairwise>(obj)) return f(obj.cast<BroadbandPairwise&>());
    detail::fail("estimator", "a PairwiseEstimator, a PerfectEstimator, a BandPairwiseEstimator or a BroadbandPairwiseEstimator");
}

/// The cameras' shares of the light an estimator's instrument gives: one camera, or one per sub-band for
/// `BandPairwiseEstimator` (its sub-band weights: with none given, each sub-band's light).
template <class E>
std::vector<double> cameras_for(const E& estimator) {
    if constexpr (std::is_same_v<E, BandPairwise>) return estimator.weights();
    else return {1.0};
}

FieldEstimate estimate_with(const py::object& estimator, const py::object& instrument, const py::object& command) {
    return with_estimator(estimator, [&](auto& e) {
        AnyInstrument inst(instrument, cameras_for(e));
        const Vector c = to_vector(command, "estimate command");
        py::gil_scoped_release release;
        return FieldEstimate(e.estimate(inst, c));
    });
}

using Calibration = ModelCalibration<LyotCoronagraph>;

/// When and from how many images the loop calibrates its model.
struct CalibrationSchedule {
    py::object calibration = py::none();
    int after = 1;
    int every = 0;
    std::size_t exposures = 64;
    bool relinearizes_controller = true;
};

/// How the loop steers beside its gain: the regularisation's schedule, and corrections through the model's field.
struct ModelSteering {
    py::object regularization = py::none();
    int model_steps = 1;
    int model_iterations = 1;
    py::object model_field = py::none();
};

/// A Jacobian of a model around each command, made in C++ (`relinearization`): the loop calls it without Python.
struct JacobianHook {
    std::function<Jacobian(const Vector&)> function;
};
/// A model's dark-hole field at each command, made in C++ (`model_field`): the loop calls it without Python.
struct FieldHook {
    std::function<ComplexVector(const Vector&)> function;
};

/// Rings (inner, outer λ/D, weight) as the library's.
std::vector<RadialWeight> rings_from(const std::vector<std::tuple<double, double, double>>& rings) {
    std::vector<RadialWeight> out;
    for (const auto& [inner, outer, weight] : rings) out.push_back({.inner_lambda_d = inner, .outer_lambda_d = outer, .weight = weight});
    return out;
}

/// A pair-wise estimator over a dark hole or a registration, its probes checked against the model's actuators and the
/// probe fields computed without the GIL.
template <class C, class Where>
AnyPairwise pairwise_over(const OpticalModel<C>& model, const Where& where, const std::vector<py::object>& probes, const PairwiseOptions& options) {
    std::vector<Vector> p;
    for (const auto& probe : probes) p.push_back(to_vector(probe, "PairwiseEstimator probes", model.actuator_count()));
    py::gil_scoped_release release;
    return {PairwiseEstimator<C>(model, where, std::move(p), options)};
}

/// `jacobian(model, where, command)` over a dark hole or a registration, without the GIL, its progress told to Python.
template <class C, class Where>
Jacobian jacobian_over(const OpticalModel<C>& model, const Where& where, const py::object& command, const py::object& progress) {
    const Vector c = to_vector(command, "jacobian command", model.actuator_count());
    const PythonProgress hook(progress);
    Jacobian g;
    {
        py::gil_scoped_release release;
        g = jacobian(model, where, c, hook.as<JacobianProgress>());
    }
    hook.rethrow();
    return g;
}

/// The loop's `jacobian` hook for a model of either policy over a dark hole or a registration.
template <class C, class Where>
JacobianHook relinearization_over(const OpticalModel<C>& model, const Where& where) {
    return {relinearization(model, where)};
}
/// The loop's `model_field` hook for a model of either policy over a dark hole or a registration.
template <class C, class Where>
FieldHook model_field_over(const OpticalModel<C>& model, const Where& where) {
    return {model_field(model, where)};
}

/// The loop's options from keyword arguments; Python callables are wrapped to run with the GIL.
template <class R>
LoopOptions<R> loop_options(int iterations, int relinearize_every, const py::object& jacobian_function, int max_rising, double max_rise_factor,
                            double gain_backoff, const py::object& checkpoint, const CalibrationSchedule& schedule, const ModelSteering& steering) {
    LoopOptions<R> o{.iterations = iterations, .relinearize_every = relinearize_every};
    o.max_rising_iterations = max_rising;
    o.max_rise_factor = max_rise_factor;
    o.gain_backoff = gain_backoff;
    o.model_steps = steering.model_steps;
    o.model_iterations = steering.model_iterations;
    if (!steering.regularization.is_none()) {
        if (!py::isinstance<RelaxAndBump>(steering.regularization)) detail::fail("run_dark_hole_loop regularization", "a darkhole.RelaxAndBump schedule");
        if constexpr (std::is_same_v<R, Tikhonov>) o.regularization = steering.regularization.cast<RelaxAndBump>();
        else detail::fail("run_dark_hole_loop regularization", "a controller with Tikhonov regularisation for a RelaxAndBump schedule", "truncated SVD");
    }
    if (!steering.model_field.is_none()) {
        if (py::isinstance<FieldHook>(steering.model_field)) {
            o.model_field = steering.model_field.cast<const FieldHook&>().function;
        } else {
            auto f = std::make_shared<py::object>(steering.model_field);
            o.model_field = [f](const Vector& command) {
                py::gil_scoped_acquire gil;
                return to_complex_vector((*f)(to_numpy(command)), "run_dark_hole_loop model_field(command)");
            };
        }
    }
    if (!jacobian_function.is_none() && py::isinstance<JacobianHook>(jacobian_function)) {
        o.jacobian = jacobian_function.cast<const JacobianHook&>().function;
    } else if (!jacobian_function.is_none()) {
        if (py::isinstance<JacobianPlan<LyotCoronagraph>>(jacobian_function))
            detail::fail("run_dark_hole_loop jacobian", "a function of the command (e.g. lambda c: plan(model, c))");
        auto f = std::make_shared<py::object>(jacobian_function);
        o.jacobian = [f](const Vector& command) {
            py::gil_scoped_acquire gil;
            const py::object g = (*f)(to_numpy(command));
            if (!py::isinstance<Jacobian>(g)) detail::fail("run_dark_hole_loop jacobian(command)", "a darkhole.Jacobian");
            return g.template cast<Jacobian>();
        };
    }
    if (!checkpoint.is_none()) {
        const std::filesystem::path path = checkpoint.cast<std::filesystem::path>();
        o.checkpoint = [path](const LoopCheckpoint& state) { write_checkpoint(path, state); };
    }
    if (!schedule.calibration.is_none()) {
        if (!py::isinstance<Calibration>(schedule.calibration)) detail::fail("run_dark_hole_loop calibration", "a darkhole.ModelCalibration");
        calibrate_with(o, schedule.calibration.cast<Calibration&>());
        o.calibrate_after = schedule.after;
        o.calibrate_every = schedule.every;
        o.calibration_exposures = schedule.exposures;
        o.calibration_relinearizes_controller = schedule.relinearizes_controller;
    }
    return o;
}

std::vector<IterationRecord> run_loop(const py::object& instrument, const py::object& estimator, const py::object& controller, const py::object& command,
                                      const std::optional<std::filesystem::path>& resume_from, int iterations, int relinearize_every,
                                      const py::object& jacobian_function, int max_rising, double max_rise_factor, double gain_backoff,
                                      const py::object& checkpoint, const py::object& observer, const CalibrationSchedule& schedule,
                                      const ModelSteering& steering) {
    std::optional<Vector> start;
    if (!resume_from) start = to_vector(command, "run_dark_hole_loop command");
    std::function<void(const IterationRecord&)> observe = [](const IterationRecord&) {};
    if (!observer.is_none()) {
        auto f = std::make_shared<py::object>(observer);
        observe = [f](const IterationRecord& r) {
            py::gil_scoped_acquire gil;
            (*f)(py::cast(r, py::return_value_policy::copy));  // a copy: the observer may keep it
        };
    }
    return with_estimator(estimator, [&](auto& e) {
        AnyInstrument inst(instrument, cameras_for(e));
        return with_controller(controller, [&](auto& efc) {
            using R = typename std::decay_t<decltype(efc)>::regularization_type;
            const LoopOptions<R> options =
                loop_options<R>(iterations, relinearize_every, jacobian_function, max_rising, max_rise_factor, gain_backoff, checkpoint, schedule, steering);
            std::optional<LoopCheckpoint> state;
            if (resume_from) state = read_checkpoint(*resume_from).state;
            py::gil_scoped_release release;
            if (state) return resume_dark_hole_loop(inst, e, efc, std::move(*state), options, observe);
            return run_dark_hole_loop(inst, e, efc, *start, options, observe);
        });
    });
}

}  // namespace

void bind_control(py::module_& m) {
    m.def("probes_below_obstruction", [](const DeformableMirror& dm, double obstruction_diameter, double height_m, int count) {
        return probes_below_obstruction(dm, obstruction_diameter, height_m, count);
    }, py::arg("dm"), py::arg("obstruction_diameter"), py::arg("height_m"), py::arg("count") = 2,
          "The paper's probes: pokes of neighbouring actuators just below the Lyot stop's central obstruction (a list of commands).");

    py::class_<FieldEstimate>(m, "FieldEstimate", "A dark-hole field estimate: one complex value per dark-hole pixel and whether it is usable.")
        .def_readonly("field", &FieldEstimate::field)
        .def_readonly("valid", &FieldEstimate::valid)
        .def_readonly("bad_pixels", &FieldEstimate::bad_pixels)
        .def_readonly("images", &FieldEstimate::images)
        .def_readonly("commands", &FieldEstimate::commands)
        .def("__repr__", [](const FieldEstimate& e) {
            return repr_of("FieldEstimate", {{"pixels", repr_value(e.field.size())}, {"usable", repr_value(e.valid.count())},
                                             {"bad_pixels", repr_value(e.bad_pixels)}});
        });

    py::class_<AdaptiveProbes>(m, "AdaptiveProbes",
                               "Probe heights that follow the dark hole (FALCO's rule): each probe scaled by s = sqrt(sqrt(mean x reference) / I0), "
                               "I0 the probes' mean model intensity at their given heights, clamped to [min_scale, max_scale].")
        .def(py::init([](bool enabled, double reference, double min_scale, double max_scale) {
            return AdaptiveProbes{.enabled = enabled, .reference = reference, .min_scale = min_scale, .max_scale = max_scale};
        }), py::arg("enabled") = false, py::arg("reference") = 1e-5, py::arg("min_scale") = 0.1, py::arg("max_scale") = 1.0)
        .def_readwrite("enabled", &AdaptiveProbes::enabled)
        .def_readwrite("reference", &AdaptiveProbes::reference)
        .def_readwrite("min_scale", &AdaptiveProbes::min_scale)
        .def_readwrite("max_scale", &AdaptiveProbes::max_scale)
        .def("scale_for", &AdaptiveProbes::scale_for, py::arg("mean_intensity"), py::arg("nominal_intensity"),
             "the scale for a dark hole of this mean and probes of this mean model intensity at their given heights")
        .def("__repr__", [](const AdaptiveProbes& a) {
            return repr_of("AdaptiveProbes", {{"enabled", repr_value(a.enabled)}, {"reference", repr_value(a.reference)},
                                              {"min_scale", repr_value(a.min_scale)}, {"max_scale", repr_value(a.max_scale)}});
        });

    py::class_<PairwiseOptions>(m, "PairwiseOptions", "Settings of pair-wise probing.")
        .def(py::init([](double max_condition, bool follow_dm, double outlier_factor, const AdaptiveProbes& adaptive) {
            PairwiseOptions o;
            o.max_condition = max_condition;
            o.follow_dm = follow_dm;
            o.outlier_factor = outlier_factor;
            o.adaptive = adaptive;
            return o;
        }), py::arg("max_condition") = 20.0, py::arg("follow_dm") = false, py::arg("outlier_factor") = 0.0, py::arg("adaptive") = AdaptiveProbes{})
        .def_readwrite("max_condition", &PairwiseOptions::max_condition)
        .def_readwrite("follow_dm", &PairwiseOptions::follow_dm)
        .def_readwrite("outlier_factor", &PairwiseOptions::outlier_factor)
        .def_readwrite("adaptive", &PairwiseOptions::adaptive)
        .def("__repr__", [](const PairwiseOptions& o) {
            return repr_of("PairwiseOptions", {{"max_condition", repr_value(o.max_condition)}, {"follow_dm", repr_value(o.follow_dm)},
                                               {"outlier_factor", repr_value(o.outlier_factor)}, {"adaptive", repr_value(o.adaptive)}});
        });

    py::class_<AnyPairwise>(m, "PairwiseEstimator", "Pair-wise probing (Potier et al. 2020, Sect. 3.1): ± probe images → the dark-hole field.")
        .def(py::init(&pairwise_over<LyotCoronagraph, Region>), py::arg("model"), py::arg("dark_hole"), py::arg("probes"),
             py::arg("options") = PairwiseOptions{})
        .def(py::init(&pairwise_over<LyotCoronagraph, Registration>), py::arg("model"), py::arg("registration"), py::arg("probes"),
             py::arg("options") = PairwiseOptions{},
             "the same on a placed detector: the model's probe fields resampled at the registration's dark-hole pixels, images from that detector")
        .def(py::init(&pairwise_over<PhaseMask, Region>), py::arg("model"), py::arg("dark_hole"), py::arg("probes"),
             py::arg("options") = PairwiseOptions{}, "the same through a phase-mask coronagraph")
        .def("estimate", &estimate_with, py::arg("instrument"), py::arg("command"), "takes the ± probe images from the instrument and estimates")
        .def_property_readonly("usable", [](const AnyPairwise& p) { return std::visit([](const auto& e) { return BoolMap(e.usable()); }, p.estimator); },
                               "per dark-hole pixel: is its probe matrix well conditioned (a new array)")
        .def_property_readonly("flagged_count", [](const AnyPairwise& p) { return std::visit([](const auto& e) { return e.flagged_count(); }, p.estimator); },
                               "dark-hole pixels flagged as ill-conditioned")
        .def("relinearize", [](AnyPairwise& p, const py::object& command) {
            const Vector c = to_vector(command, "PairwiseEstimator.relinearize command");
            std::visit([&](auto& e) { e.relinearize(c); }, p.estimator);
        }, py::arg("command"))
        .def_property_readonly("dark_hole", [](const AnyPairwise& p) { return std::visit([](const auto& e) { return e.dark_hole(); }, p.estimator); },
                               "the region estimated")
        .def_property_readonly("probes", [](const AnyPairwise& p) { return std::visit([](const auto& e) { return e.probes(); }, p.estimator); })
        .def_property_readonly("probe_scale", [](const AnyPairwise& p) { return std::visit([](const auto& e) { return e.probe_scale(); }, p.estimator); },
                               "the factor the given probes are scaled by (1 unless adaptive)")
        .def_property_readonly("nominal_probe_intensity",
                               [](const AnyPairwise& p) { return std::visit([](const auto& e) { return e.nominal_probe_intensity(); }, p.estimator); },
                               "the probes' mean model intensity over the dark hole at their given heights and the flat DM")
        .def("follow_intensity", [](AnyPairwise& p, double mean_intensity) {
            std::visit([&](auto& e) { e.follow_intensity(mean_intensity); }, p.estimator);
        }, py::arg("mean_intensity"), "adaptive probes: scales them for a dark hole of this mean (the loop does it before each estimate)")
        .def("__repr__", [](const AnyPairwise& p) {
            return std::visit([](const auto& e) {
                return repr_of("PairwiseEstimator", {{"probes", repr_value(e.probes().size())}, {"pixels", repr_value(e.dark_hole().count())},
                                                     {"usable", repr_value(e.usable().count())}});
            }, p.estimator);
        });

    py::class_<PerfectEstimator>(m, "PerfectEstimator", "The simulation's true field (a diagnostic): the instrument must give true_field(command).")
        .def(py::init<const Region&>(), py::arg("dark_hole"))
        .def("estimate", &estimate_with, py::arg("instrument"), py::arg("command"))
        .def_property_readonly("dark_hole", &PerfectEstimator::dark_hole, "the region estimated")
        .def("__repr__", [](const PerfectEstimator& p) { return repr_of("PerfectEstimator", {{"pixels", repr_value(p.dark_hole().count())}}); });

    py::class_<Jacobian>(m, "Jacobian", "d(field at the dark-hole pixels)/d(actuator height), complex, pixels × active actuators.")
        .def_readonly("matrix", &Jacobian::matrix, "a read-only view")
        .def_readonly("actuators", &Jacobian::actuators)
        .def_readonly("actuator_count", &Jacobian::actuator_count)
        .def_readonly("pixels", &Jacobian::pixels)
        .def_readonly("command", &Jacobian::command)
        .def_readonly("dm_columns", &Jacobian::dm_columns)
        .def("__repr__", [](const Jacobian& g) {
            return repr_of("Jacobian", {{"pixels", repr_value(g.matrix.rows())}, {"active_actuators", repr_value(g.matrix.cols())},
                                        {"actuator_count", repr_value(g.actuator_count)}, {"dms", repr_value(g.dm_columns.size())}});
        });
    m.def("jacobian", &jacobian_over<LyotCoronagraph, Region>, py::arg("model"), py::arg("dark_hole"), py::arg("command"), py::arg("progress") = py::none(),
          "The Jacobian around a command, through the fast plan, on all cores. progress: called with (columns done, columns) as they "
          "finish (darkhole.progress.bar draws it)");
    m.def("jacobian", &jacobian_over<PhaseMask, Region>, py::arg("model"), py::arg("dark_hole"), py::arg("command"), py::arg("progress") = py::none(),
          "The same through a phase-mask coronagraph (a propagation per actuator: no Babinet plan).");
    m.def("jacobian", &jacobian_over<LyotCoronagraph, Registration>, py::arg("model"), py::arg("registration"), py::arg("command"), py::arg("progress") = py::none(),
          "The same at the detector pixels of a registration's dark hole: the model-region Jacobian resampled.");
    py::class_<JacobianPlan<LyotCoronagraph>>(m, "JacobianPlan", "What every Jacobian of a coronagraph shares; call it for each DM state or aberrations.")
        .def(py::init([](const Model& model, const Region& dark_hole) {
            py::gil_scoped_release release;
            return JacobianPlan<LyotCoronagraph>(model, dark_hole);
        }), py::arg("model"), py::arg("dark_hole"))
        .def("__call__", [](const JacobianPlan<LyotCoronagraph>& plan, const Model& model, const py::object& command, const py::object& progress) {
            const Vector c = to_vector(command, "JacobianPlan command", model.actuator_count());
            const PythonProgress hook(progress);
            Jacobian g;
            {
                py::gil_scoped_release release;
                g = plan(model, c, hook.as<JacobianProgress>());
            }
            hook.rethrow();
            return g;
        }, py::arg("model"), py::arg("command"), py::arg("progress") = py::none(), "progress: called with (columns done, columns)")
        .def("__repr__", [](const JacobianPlan<LyotCoronagraph>& plan) {
            return repr_of("JacobianPlan", {{"pixels", repr_value(plan.dark_hole().count())}, {"babinet_modes", repr_value(plan.babinet_modes())}});
        });

    py::class_<TruncatedSvd>(m, "TruncatedSvd", "Regularisation by keeping the `modes` largest singular values.")
        .def(py::init([](int modes) { return TruncatedSvd{modes}; }), py::arg("modes") = 700)
        .def_readwrite("modes", &TruncatedSvd::modes)
        .def("__repr__", [](const TruncatedSvd& r) { return repr_of("TruncatedSvd", {{"modes", repr_value(r.modes)}}); });
    py::class_<Tikhonov>(m, "Tikhonov", "Tikhonov regularisation, alpha relative to the largest singular value.")
        .def(py::init([](double alpha) { return Tikhonov{alpha}; }), py::arg("alpha") = 1e-3)
        .def_readwrite("alpha", &Tikhonov::alpha)
        .def("__repr__", [](const Tikhonov& r) { return repr_of("Tikhonov", {{"alpha", repr_value(r.alpha)}}); });

    py::class_<Correction>(m, "Correction", "One EFC step's new command, and what happened on the way.")
        .def_readonly("command", &Correction::command)
        .def_readonly("clipped", &Correction::clipped)
        .def_readonly("pixels_used", &Correction::pixels_used)
        .def_readonly("step_scale", &Correction::step_scale)
        .def("__repr__", [](const Correction& c) {
            return repr_of("Correction", {{"clipped", repr_value(c.clipped)}, {"pixels_used", repr_value(c.pixels_used)},
                                          {"step_scale", repr_value(c.step_scale)}});
        });

    py::class_<DmControlOptions>(m, "DmControlOptions", "What EFC sets for one of several DMs: its weight and its own limits (0: EfcOptions').")
        .def(py::init([](double weight, double stroke_limit_m, double step_limit_m) {
            return DmControlOptions{.weight = weight, .stroke_limit_m = stroke_limit_m, .step_limit_m = step_limit_m};
        }), py::arg("weight") = 1.0, py::arg("stroke_limit_m") = 0.0, py::arg("step_limit_m") = 0.0)
        .def_readwrite("weight", &DmControlOptions::weight, "scales the DM's Jacobian columns: a larger weight lets it move more")
        .def_readwrite("stroke_limit_m", &DmControlOptions::stroke_limit_m, "largest absolute height of its actuators, m (0: EfcOptions')")
        .def_readwrite("step_limit_m", &DmControlOptions::step_limit_m, "largest change of its actuators in one step, m (0: EfcOptions')")
        .def("__repr__", [](const DmControlOptions& o) {
            return repr_of("DmControlOptions", {{"weight", repr_value(o.weight)}, {"stroke_limit_m", repr_value(o.stroke_limit_m)},
                                                {"step_limit_m", repr_value(o.step_limit_m)}});
        });

    py::class_<EfcOptions>(m, "EfcOptions", "EFC's gain, limits, per-DM options and pixel weights (what Efc and AdjointEfc take).")
        .def(py::init([](double gain, double stroke_limit_m, double step_limit_m, double rank_threshold, std::vector<DmControlOptions> dms,
                         const py::object& pixel_weights) {
            EfcOptions o{.gain = gain, .stroke_limit_m = stroke_limit_m, .step_limit_m = step_limit_m, .rank_threshold = rank_threshold,
                         .dms = std::move(dms)};
            if (!pixel_weights.is_none()) o.pixel_weights = to_vector(pixel_weights, "EfcOptions pixel_weights");
            return o;
        }), py::arg("gain") = 0.5, py::arg("stroke_limit_m") = 0.0, py::arg("step_limit_m") = 0.0, py::arg("rank_threshold") = 1e-7,
             py::arg("dms") = std::vector<DmControlOptions>{}, py::arg("pixel_weights") = py::none())
        .def_readwrite("gain", &EfcOptions::gain, "the fraction of the computed step applied, in (0, 2]")
        .def_readwrite("stroke_limit_m", &EfcOptions::stroke_limit_m, "largest absolute height an active actuator may reach, m (0: no limit)")
        .def_readwrite("step_limit_m", &EfcOptions::step_limit_m,
                       "largest change of any actuator in one step, m; a larger step is scaled down as a whole (0: no limit)")
        .def_readwrite("rank_threshold", &EfcOptions::rank_threshold, "singular values below this fraction of the largest count as zero")
        .def_readwrite("dms", &EfcOptions::dms, "one DmControlOptions per DM of the Jacobian, or none")
        .def_property("pixel_weights", [](const EfcOptions& o) { return to_numpy(o.pixel_weights); },
                      [](EfcOptions& o, const py::object& w) { o.pixel_weights = to_vector(w, "EfcOptions pixel_weights"); },
                      "one intensity weight per Jacobian row (FALCO's spatial weights); empty: every row 1")
        .def("__repr__", [](const EfcOptions& o) {
            // reads back as itself, but for the pixel weights, which it counts
            std::string out = repr_of("EfcOptions", {{"gain", repr_value(o.gain)}, {"stroke_limit_m", repr_value(o.stroke_limit_m)},
                                                     {"step_limit_m", repr_value(o.step_limit_m)}, {"rank_threshold", repr_value(o.rank_threshold)},
                                                     {"dms", repr_value(o.dms)}});
            if (o.pixel_weights.size() > 0) out.insert(out.size() - 1, ", pixel_weights=<" + std::to_string(o.pixel_weights.size()) + " weights>");
            return out;
        });

    py::class_<AnyEfc>(m, "Efc", "Electric field conjugation with truncated-SVD or Tikhonov regularisation.")
        .def(py::init(&make_efc), py::arg("jacobian"), py::arg("regularization"), py::arg("options") = py::none(), py::arg("gain") = py::none(),
             py::arg("stroke_limit_m") = py::none(), py::arg("step_limit_m") = py::none(), py::arg("pixel_weights") = py::none(),
             "options: an EfcOptions (default: EfcOptions()); gain, stroke_limit_m, step_limit_m and pixel_weights (one intensity weight "
             "per Jacobian row, FALCO's spatial weights), when given, take precedence over it")
        .def_property_readonly("options", [](const AnyEfc& k) { return std::visit([](const auto& efc) { return efc.options(); }, k.efc); },
                               "the gain, limits, weights and per-DM options in use")
        .def("correct", [](AnyEfc& k, const FieldEstimate& e, const py::object& command) {
            const Vector c = to_vector(command, "Efc.correct command");
            return std::visit([&](auto& efc) { return efc.correct(e, c); }, k.efc);
        }, py::arg("estimate"), py::arg("command"))
        .def("step", [](AnyEfc& k, const FieldEstimate& e) { return std::visit([&](auto& efc) { return Vector(efc.step(e)); }, k.efc); },
             py::arg("estimate"))
        .def("set_jacobian", [](AnyEfc& k, const Jacobian& g) {
            py::gil_scoped_release release;
            std::visit([&](auto& efc) { efc.set_jacobian(g); }, k.efc);
        }, py::arg("jacobian"))
        .def("set_gain", [](AnyEfc& k, double gain) { std::visit([&](auto& efc) { efc.set_gain(gain); }, k.efc); }, py::arg("gain"))
        .def("use_pixels", [](AnyEfc& k, const Eigen::Array<bool, Eigen::Dynamic, 1>& usable) {
            std::visit([&](auto& efc) { efc.use_pixels(usable); }, k.efc);
        }, py::arg("usable"), "restricts the decomposition to an estimator's usable pixels (its `usable`), as the experiment does")
        .def_property_readonly("singular_values", [](const AnyEfc& k) { return std::visit([](const auto& efc) { return efc.singular_values(); }, k.efc); })
        .def_property_readonly("rank", [](const AnyEfc& k) { return std::visit([](const auto& efc) { return efc.rank(); }, k.efc); })
        .def_property_readonly("gain", [](const AnyEfc& k) { return std::visit([](const auto& efc) { return efc.options().gain; }, k.efc); })
        .def("__repr__", [](const AnyEfc& k) {
            // not the rank: it may need the decomposition, which a repr should not start
            return std::visit([](const auto& efc) {
                using R = typename std::decay_t<decltype(efc)>::regularization_type;
                std::string regularization;
                if constexpr (std::is_same_v<R, TruncatedSvd>) regularization = "TruncatedSvd(modes=" + repr_value(efc.regularization().modes) + ")";
                else regularization = "Tikhonov(alpha=" + repr_value(efc.regularization().alpha) + ")";
                return repr_of("Efc", {{"regularization", regularization}, {"gain", repr_value(efc.options().gain)},
                                       {"pixels", repr_value(efc.jacobian().matrix.rows())}, {"active_actuators", repr_value(efc.jacobian().matrix.cols())}});
            }, k.efc);
        });

    py::class_<AdjointSolve>(m, "AdjointSolve", "What an AdjointEfc step took: s_max, Lanczos steps, iterations, products with G and Gᴴ.")
        .def_readonly("largest_singular_value", &AdjointSolve::largest_singular_value)
        .def_readonly("lanczos_steps", &AdjointSolve::lanczos_steps)
        .def_readonly("iterations", &AdjointSolve::iterations)
        .def_readonly("bounded_evaluations", &AdjointSolve::bounded_evaluations)
        .def_readonly("products", &AdjointSolve::products)
        .def_readonly("relative_residual", &AdjointSolve::relative_residual)
        .def("__repr__", [](const AdjointSolve& a) {
            return "AdjointSolve(iterations=" + std::to_string(a.iterations) + ", products=" + std::to_string(a.products) + ")";
        });

    py::class_<Adjoint>(m, "AdjointEfc",
                        "EFC with Tikhonov regularisation from the model's adjoint, no Jacobian formed: the step of Efc(jacobian, Tikhonov(alpha)) "
                        "around the command it corrects, the stroke and step limits as bounds.")
        .def(py::init([](const Model& model, const Region& dark_hole, const Tikhonov& regularization, const std::optional<EfcOptions>& options,
                         std::optional<double> gain, std::optional<double> stroke_limit_m, std::optional<double> step_limit_m,
                         const py::object& pixel_weights, double tolerance, int max_iterations) {
            const EfcOptions o = efc_options(options, gain, stroke_limit_m, step_limit_m, pixel_weights, dark_hole.count(), "AdjointEfc");
            return Adjoint(ModelResponse<LyotCoronagraph>(model, dark_hole), regularization, o, {.tolerance = tolerance, .max_iterations = max_iterations});
        }), py::keep_alive<1, 2>(), py::arg("model"), py::arg("dark_hole"), py::arg("regularization"), py::arg("options") = py::none(),
             py::arg("gain") = py::none(), py::arg("stroke_limit_m") = py::none(), py::arg("step_limit_m") = py::none(),
             py::arg("pixel_weights") = py::none(), py::arg("tolerance") = 1e-10, py::arg("max_iterations") = 2000,
             "model: read at every step (pass calibration.model to follow a calibration); options: an EfcOptions, the keywords "
             "taking precedence over it as for Efc; tolerance: the solve's relative residual")
        .def_property_readonly("options", &Adjoint::options, "the gain, limits, weights and per-DM options in use")
        .def("correct", [](Adjoint& k, const FieldEstimate& e, const py::object& command) {
            const Vector c = to_vector(command, "AdjointEfc.correct command");
            py::gil_scoped_release release;
            return k.correct(e, c);
        }, py::arg("estimate"), py::arg("command"))
        .def("step", [](Adjoint& k, const FieldEstimate& e, const py::object& command) {
            const Vector c = to_vector(command, "AdjointEfc.step command");
            py::gil_scoped_release release;
            return Vector(k.step(e, c));
        }, py::arg("estimate"), py::arg("command"), "the step on the active actuators (gain applied, no bounds) around `command`")
        .def("set_gain", &Adjoint::set_gain, py::arg("gain"))
        .def_property_readonly("gain", [](const Adjoint& k) { return k.options().gain; })
        .def_property_readonly("last_solve", &Adjoint::last_solve)
        .def("__repr__", [](const Adjoint& k) {
            return "AdjointEfc(alpha=" + std::string(py::str(py::float_(k.regularization().alpha))) + ", gain=" +
                   std::string(py::str(py::float_(k.options().gain))) + ")";
        });

    m.def("band_radial_weights", [](const Polychromatic& model, const Region& dark_hole, const std::vector<std::tuple<double, double, double>>& rings) {
        return band_radial_weights(model, dark_hole, rings_from(rings));
    }, py::arg("band_model"), py::arg("dark_hole"), py::arg("rings"),
          "The same over a band: each sub-band's rings in its own λ/D, stacked as band_jacobian's rows.");
    m.def("band_radial_weights", [](const Polychromatic& model, const std::vector<Registration>& registrations,
                                    const std::vector<std::tuple<double, double, double>>& rings) {
        return band_radial_weights(model, registrations, rings_from(rings));
    }, py::arg("band_model"), py::arg("registrations"), py::arg("rings"), "The same on a placed detector (sub_band_registrations).");
    m.def("radial_weights", [](const Region& dark_hole, const std::vector<std::tuple<double, double, double>>& rings) {
        return radial_weights(dark_hole, rings_from(rings));
    }, py::arg("dark_hole"), py::arg("rings"),
          "EFC's pixel weights from rings [(inner, outer λ/D, weight), …]: each pixel's intensity counts `weight` times in its ring, once elsewhere.");

    py::class_<RelaxAndBump>(m, "RelaxAndBump",
                             "A schedule of the Tikhonov parameter: alpha0 halved each iteration down to floor x alpha0, back to alpha0 every "
                             "bump_every-th iteration (the loop's regularization).")
        .def(py::init([](double alpha0, double floor, int bump_every) { return RelaxAndBump{.alpha0 = alpha0, .floor = floor, .bump_every = bump_every}; }),
             py::arg("alpha0") = 1e-2, py::arg("floor") = 0.25, py::arg("bump_every") = 5)
        .def_readwrite("alpha0", &RelaxAndBump::alpha0, "alpha at the bumps, relative to the largest singular value")
        .def_readwrite("floor", &RelaxAndBump::floor, "the lowest alpha, as a fraction of alpha0")
        .def_readwrite("bump_every", &RelaxAndBump::bump_every, "alpha returns to alpha0 on every multiple of this iteration")
        .def("__call__", [](const RelaxAndBump& r, int iteration) { return r(iteration)->alpha; }, py::arg("iteration"),
             "the Tikhonov parameter of `iteration` (1-based)")
        .def("__repr__", [](const RelaxAndBump& r) {
            return repr_of("RelaxAndBump", {{"alpha0", repr_value(r.alpha0)}, {"floor", repr_value(r.floor)}, {"bump_every", repr_value(r.bump_every)}});
        });

    py::class_<JacobianHook>(m, "JacobianFunction", "A model's Jacobian around each command it is given, from one plan kept from the first call "
                                                    "(relinearization); the loop calls it without Python.")
        .def("__call__", [](const JacobianHook& h, const py::object& command) {
            const Vector c = to_vector(command, "JacobianFunction command");
            py::gil_scoped_release release;
            return h.function(c);
        }, py::arg("command"))
        .def("__repr__", [](const JacobianHook&) { return std::string("JacobianFunction()"); });
    py::class_<FieldHook>(m, "FieldFunction", "A model's dark-hole field at each command, in its Jacobian's rows (model_field); the loop calls it "
                                              "without Python.")
        .def("__call__", [](const FieldHook& h, const py::object& command) {
            const Vector c = to_vector(command, "FieldFunction command");
            py::gil_scoped_release release;
            return h.function(c);
        }, py::arg("command"))
        .def("__repr__", [](const FieldHook&) { return std::string("FieldFunction()"); });
    m.def("relinearization", &relinearization_over<LyotCoronagraph, Region>,
          py::arg("model"), py::arg("dark_hole"), py::keep_alive<0, 1>(),
          "The loop's `jacobian` for `model` over `dark_hole`: a Jacobian around each command, from one JacobianPlan.");
    m.def("relinearization", [](const Polychromatic& model, const Region& dark_hole, std::vector<double> weights) {
        return JacobianHook{band_relinearization(model, dark_hole, sub_band_weights(model.band(), std::move(weights)))};
    }, py::arg("model"), py::arg("dark_hole"), py::arg("weights") = std::vector<double>{}, py::keep_alive<0, 1>(),
          "The same over a band: band_jacobian around each command (weights as band_jacobian's).");
    m.def("relinearization", [](const Polychromatic& model, const std::vector<Registration>& registrations, std::vector<double> weights) {
        return JacobianHook{band_relinearization(model, registrations, sub_band_weights(model.band(), std::move(weights)))};
    }, py::arg("model"), py::arg("registrations"), py::arg("weights") = std::vector<double>{}, py::keep_alive<0, 1>(),
          "The same over a band on a placed detector (sub_band_registrations).");
    m.def("relinearization", &relinearization_over<LyotCoronagraph, Registration>,
          py::arg("model"), py::arg("registration"), py::keep_alive<0, 1>(), "The same on a placed detector: each Jacobian resampled at its dark-hole pixels.");
    m.def("relinearization", &relinearization_over<PhaseMask, Region>,
          py::arg("model"), py::arg("dark_hole"), py::keep_alive<0, 1>(), "The same through a phase-mask coronagraph.");
    m.def("model_field", &model_field_over<LyotCoronagraph, Region>, py::arg("model"),
          py::arg("dark_hole"), py::keep_alive<0, 1>(), "The loop's `model_field` for `model` over `dark_hole`.");
    m.def("model_field", &model_field_over<PhaseMask, Region>,
          py::arg("model"), py::arg("dark_hole"), py::keep_alive<0, 1>(), "The same through a phase-mask coronagraph.");
    m.def("model_field", &model_field_over<LyotCoronagraph, Registration>,
          py::arg("model"), py::arg("registration"), py::keep_alive<0, 1>(),
          "The same on a placed detector: the field resampled at the registration's dark-hole pixels.");
    m.def("model_field", [](const Polychromatic& model, const Region& dark_hole, std::vector<double> weights) {
        return FieldHook{band_model_field(model, dark_hole, sub_band_weights(model.band(), std::move(weights)))};
    }, py::arg("model"), py::arg("dark_hole"), py::arg("weights") = std::vector<double>{}, py::keep_alive<0, 1>(),
          "The same over a band: each sub-band's field times the square root of its weight, stacked as band_jacobian's rows.");
    m.def("model_field", [](const Polychromatic& model, const std::vector<Registration>& registrations, std::vector<double> weights) {
        return FieldHook{band_model_field(model, registrations, sub_band_weights(model.band(), std::move(weights)))};
    }, py::arg("model"), py::arg("registrations"), py::arg("weights") = std::vector<double>{}, py::keep_alive<0, 1>(),
          "The same over a band on a placed detector (sub_band_registrations).");

    py::class_<IterationRecord>(m, "IterationRecord", "What one loop iteration did and measured (iteration 0: the starting image).")
        .def_readonly("iteration", &IterationRecord::iteration)
        .def_readonly("mean_normalized_intensity", &IterationRecord::mean_normalized_intensity)
        .def_readonly("valid_pixels", &IterationRecord::valid_pixels)
        .def_readonly("valid_fraction", &IterationRecord::valid_fraction)
        .def_readonly("bad_pixels", &IterationRecord::bad_pixels)
        .def_readonly("clipped_actuators", &IterationRecord::clipped_actuators)
        .def_readonly("step_scale", &IterationRecord::step_scale)
        .def_readonly("relinearized", &IterationRecord::relinearized)
        .def_readonly("reverted", &IterationRecord::reverted)
        .def_readonly("calibrated", &IterationRecord::calibrated)
        .def_readonly("calibration_cost", &IterationRecord::calibration_cost)
        .def_readonly("seconds_calibration", &IterationRecord::seconds_calibration)
        .def_readonly("probe_scale", &IterationRecord::probe_scale)
        .def_readonly("command", &IterationRecord::command, "the command after the step (a read-only view)")
        .def_readonly("image", &IterationRecord::image, "the image after the step (a read-only view)")
        .def_readonly("estimate", &IterationRecord::estimate)
        .def_readonly("seconds", &IterationRecord::seconds)
        .def("__repr__", [](const IterationRecord& r) {
            return "IterationRecord(iteration=" + std::to_string(r.iteration) + ", mean_normalized_intensity=" +
                   std::string(py::str(py::float_(r.mean_normalized_intensity))) + ")";
        });

    m.def("run_dark_hole_loop", [](const py::object& instrument, const py::object& estimator, const py::object& controller, const py::object& command,
                                   int iterations, int relinearize_every, const py::object& jacobian_function, int max_rising, double max_rise_factor,
                                   double gain_backoff, const py::object& checkpoint, const py::object& observer, const py::object& calibration,
                                   int calibrate_after, int calibrate_every, std::size_t calibration_exposures, bool calibration_relinearizes_controller,
                                   const py::object& regularization, int model_steps, int model_iterations, const py::object& model_field) {
        return run_loop(instrument, estimator, controller, command, std::nullopt, iterations, relinearize_every, jacobian_function, max_rising,
                        max_rise_factor, gain_backoff, checkpoint, observer, {calibration, calibrate_after, calibrate_every, calibration_exposures,
                                                                                         calibration_relinearizes_controller},
                        {regularization, model_steps, model_iterations, model_field});
    }, py::arg("instrument"), py::arg("estimator"), py::arg("controller"), py::arg("command"), py::kw_only(), py::arg("iterations") = 10,
          py::arg("relinearize_every") = 0, py::arg("jacobian") = py::none(), py::arg("max_rising_iterations") = 0, py::arg("max_rise_factor") = 0.0,
          py::arg("gain_backoff") = 0.5, py::arg("checkpoint") = py::none(), py::arg("observer") = py::none(), py::arg("calibration") = py::none(),
          py::arg("calibrate_after") = 1, py::arg("calibrate_every") = 0, py::arg("calibration_exposures") = 64,
          py::arg("calibration_relinearizes_controller") = true, py::arg("regularization") = py::none(), py::arg("model_steps") = 1,
          py::arg("model_iterations") = 1, py::arg("model_field") = py::none(),
          R"(Runs PW + EFC from `command` for `iterations` iterations; returns the records of iterations 0 … iterations.

instrument: a SimulatedInstrument or any object with image(command) -> 2-D float64 array and focal_grid (a FocalGrid
property, or a method returning one).
jacobian: a function command -> Jacobian, needed when relinearize_every > 0 or with a calibration (then of the
calibration's model: lambda c: plan(calibration.model, c)). checkpoint: a FITS path rewritten (atomically) after
every iteration, for resume_dark_hole_loop. observer: called with each IterationRecord (a copy, to keep).
calibration: a ModelCalibration fitted to the loop's latest `calibration_exposures` images after iteration
`calibrate_after` and then every `calibrate_every` (0: once); the estimator and (unless
calibration_relinearizes_controller is false) the Jacobian then follow its model. regularization: a RelaxAndBump
schedule of the Tikhonov parameter. model_steps, model_iterations: corrections in steps through the model's field
(Efc.correct_through), and corrections repeated on the model per image, each re-linearised; both need model_field, a
function command -> the model's dark-hole field in the Jacobian's rows (model_field(model, hole) computes it in C++,
as relinearization(model, hole) the Jacobian).)");
    m.def("resume_dark_hole_loop", [](const py::object& instrument, const py::object& estimator, const py::object& controller,
                                      const std::filesystem::path& from, int iterations, int relinearize_every, const py::object& jacobian_function,
                                      int max_rising, double max_rise_factor, double gain_backoff, const py::object& checkpoint, const py::object& observer,
                                      const py::object& calibration, int calibrate_after, int calibrate_every, std::size_t calibration_exposures,
                                      bool calibration_relinearizes_controller, const py::object& regularization, int model_steps, int model_iterations,
                                      const py::object& model_field) {
        return run_loop(instrument, estimator, controller, py::none(), from, iterations, relinearize_every, jacobian_function, max_rising,
                        max_rise_factor, gain_backoff, checkpoint, observer, {calibration, calibrate_after, calibrate_every, calibration_exposures,
                                                                                         calibration_relinearizes_controller},
                        {regularization, model_steps, model_iterations, model_field});
    }, py::arg("instrument"), py::arg("estimator"), py::arg("controller"), py::arg("checkpoint_file"), py::kw_only(), py::arg("iterations") = 10,
          py::arg("relinearize_every") = 0, py::arg("jacobian") = py::none(), py::arg("max_rising_iterations") = 0, py::arg("max_rise_factor") = 0.0,
          py::arg("gain_backoff") = 0.5, py::arg("checkpoint") = py::none(), py::arg("observer") = py::none(), py::arg("calibration") = py::none(),
          py::arg("calibrate_after") = 1, py::arg("calibrate_every") = 0, py::arg("calibration_exposures") = 64,
          py::arg("calibration_relinearizes_controller") = true, py::arg("regularization") = py::none(), py::arg("model_steps") = 1,
          py::arg("model_iterations") = 1, py::arg("model_field") = py::none(),
          "Continues a loop from the checkpoint file a run wrote, up to `iterations` in all (the same options as run_dark_hole_loop).");

    py::class_<CalibrationOptions>(m, "CalibrationOptions", "How a model calibration weighs the data and its prior, and how long it searches.")
        .def(py::init([](double phase_rms_rad, double log_amplitude_rms, bool fit_log_amplitude, double peak_photons, double read_noise_e,
                         double saturation, int max_iterations, int memory, double tolerance, int refine_iterations,
                         const std::string& patch_propagation, bool single_precision) {
            return CalibrationOptions{.phase_rms_rad = phase_rms_rad, .log_amplitude_rms = log_amplitude_rms, .fit_log_amplitude = fit_log_amplitude,
                                      .peak_photons = peak_photons, .read_noise_e = read_noise_e, .saturation = saturation,
                                      .max_iterations = max_iterations, .memory = memory, .tolerance = tolerance,
                                      .refine_iterations = refine_iterations, .patch_propagation = patches_from(patch_propagation),
                                      .single_precision = single_precision};
        }), py::arg("phase_rms_rad") = 0.5, py::arg("log_amplitude_rms") = 0.15, py::arg("fit_log_amplitude") = true,
             py::arg("peak_photons") = 1e10, py::arg("read_noise_e") = 0.0, py::arg("saturation") = std::numeric_limits<double>::infinity(),
             py::arg("max_iterations") = 100, py::arg("memory") = 10, py::arg("tolerance") = 1e-6, py::arg("refine_iterations") = 10,
             py::arg("patch_propagation") = "where_cheaper", py::arg("single_precision") = false)
        .def_readwrite("phase_rms_rad", &CalibrationOptions::phase_rms_rad, "prior rms of the fitted phase over the pupil, radians")
        .def_readwrite("log_amplitude_rms", &CalibrationOptions::log_amplitude_rms, "prior rms of the fitted log-amplitude")
        .def_readwrite("fit_log_amplitude", &CalibrationOptions::fit_log_amplitude, "fit the log-amplitude as well as the phase")
        .def_readwrite("peak_photons", &CalibrationOptions::peak_photons, "photons in the off-axis PSF's peak per exposure (the weights)")
        .def_readwrite("read_noise_e", &CalibrationOptions::read_noise_e, "read noise, electrons rms (the weights)")
        .def_readwrite("saturation", &CalibrationOptions::saturation, "pixels at or above this level are left out")
        .def_readwrite("max_iterations", &CalibrationOptions::max_iterations, "L-BFGS iterations at most")
        .def_readwrite("memory", &CalibrationOptions::memory, "correction pairs L-BFGS keeps")
        .def_readwrite("tolerance", &CalibrationOptions::tolerance, "the relative decrease over 5 iterations below which the search stops")
        .def_readwrite("refine_iterations", &CalibrationOptions::refine_iterations, "after a coarse search, the iterations at most on the model itself")
        .def_readwrite("single_precision", &CalibrationOptions::single_precision,
                       "image the Lyot plane on the detector in single precision (about twice as fast; for a coarse search)")
        .def_property("prior", [](const CalibrationOptions& o) { return o.prior == CalibrationOptions::Prior::white ? "white" : "power_law"; },
                      [](CalibrationOptions& o, const std::string& name) {
                          if (name == "white") o.prior = CalibrationOptions::Prior::white;
                          else if (name == "power_law") o.prior = CalibrationOptions::Prior::power_law;
                          else detail::fail("CalibrationOptions prior", "\"white\" or \"power_law\"", "\"", name, "\"");
                      },
                      "the coefficients' prior: \"white\" (independent, for smooth bases) or \"power_law\" (a pixel basis's 1/f^2 maps)")
        .def_property("patch_propagation", [](const CalibrationOptions& o) { return patches_name(o.patch_propagation); },
                      [](CalibrationOptions& o, const std::string& name) { o.patch_propagation = patches_from(name); },
                      "\"where_cheaper\", \"always\" or \"never\": probe images propagated as patches of the image they probe around")
        .def("__repr__", [](const CalibrationOptions& o) {
            // reads back as itself (an infinite saturation, the default, is left out)
            std::string out = repr_of("CalibrationOptions",
                                      {{"phase_rms_rad", repr_value(o.phase_rms_rad)}, {"log_amplitude_rms", repr_value(o.log_amplitude_rms)},
                                       {"fit_log_amplitude", repr_value(o.fit_log_amplitude)}, {"peak_photons", repr_value(o.peak_photons)},
                                       {"read_noise_e", repr_value(o.read_noise_e)}, {"max_iterations", repr_value(o.max_iterations)},
                                       {"memory", repr_value(o.memory)}, {"tolerance", repr_value(o.tolerance)},
                                       {"refine_iterations", repr_value(o.refine_iterations)},
                                       {"patch_propagation", repr_value(patches_name(o.patch_propagation))}});
            if (std::isfinite(o.saturation)) out.insert(out.size() - 1, ", saturation=" + repr_value(o.saturation));
            return out;
        });

    py::class_<CalibrationReport>(m, "CalibrationReport", "What a calibration found and how it got there.")
        .def_readonly("aberrations", &CalibrationReport::aberrations, "the calibrated aberrations: the model's plus the fitted maps")
        .def_property_readonly("coefficients", [](const CalibrationReport& r) { return to_numpy(r.coefficients); }, "the fitted coefficients, β's then α's")
        .def_readonly("initial_cost", &CalibrationReport::initial_cost, "the cost per data point before the search")
        .def_readonly("final_cost", &CalibrationReport::final_cost, "the cost per data point after it")
        .def_readonly("iterations", &CalibrationReport::iterations, "L-BFGS iterations on the model")
        .def_readonly("evaluations", &CalibrationReport::evaluations, "evaluations of the cost on the model")
        .def_readonly("coarse_iterations", &CalibrationReport::coarse_iterations, "L-BFGS iterations on the coarse model first (0: none)")
        .def_readonly("coarse_evaluations", &CalibrationReport::coarse_evaluations, "evaluations of the cost on the coarse model")
        .def_readonly("coarse_kept", &CalibrationReport::coarse_kept,
                      "whether the coarse search's maps were kept (the model found them better than its start; false when none ran)")
        .def_readonly("exposures", &CalibrationReport::exposures, "exposures fitted")
        .def_readonly("patch_exposures", &CalibrationReport::patch_exposures, "of those, the ones propagated as patches")
        .def_readonly("data_points", &CalibrationReport::data_points, "pixels × exposures compared, less the ones left out")
        .def_readonly("seconds", &CalibrationReport::seconds, "wall time")
        .def_readonly("seconds_preparation", &CalibrationReport::seconds_preparation, "the part of it spent preparing the exposures")
        .def_readonly("stop", &CalibrationReport::stop, "why the search stopped")
        .def("__repr__", [](const CalibrationReport& r) {
            return repr_of("CalibrationReport", {{"final_cost", repr_value(r.final_cost)}, {"iterations", repr_value(r.iterations)},
                                                 {"exposures", repr_value(r.exposures)}, {"stop", repr_value(r.stop)}});
        });

    py::class_<CalibrationBasis>(m, "CalibrationBasis",
                                 "Real functions on the pupil grid whose sums are the calibrated maps (alpha = sum a_j h_j, beta = sum b_j h_j).")
        .def_static("finer_than", [](const DeformableMirror& dm, const py::object& support, int refinement) {
            return CalibrationBasis::finer_than(dm, to_image(support, "CalibrationBasis support", dm.grid().size(), dm.grid().size()), refinement);
        }, py::arg("dm"), py::arg("support"), py::arg("refinement") = 2,
                    "Gaussians `refinement` times as dense as the DM's actuators, with its coupling, where `support` > 0 (the default basis)")
        .def_static("influence_functions", [](const DeformableMirror& dm, const py::object& support) {
            return CalibrationBasis::influence_functions(dm, to_image(support, "CalibrationBasis support", dm.grid().size(), dm.grid().size()));
        }, py::arg("dm"), py::arg("support"), "the DM's influence functions that meet `support`")
        .def_static("gaussian_grid", [](const PupilGrid& grid, const py::object& support, int across, double coupling) {
            return CalibrationBasis::gaussian_grid(grid, to_image(support, "CalibrationBasis support", grid.size(), grid.size()), across, coupling);
        }, py::arg("grid"), py::arg("support"), py::arg("across"), py::arg("coupling") = 0.3,
                    "Gaussians on a square grid, `across` per pupil diameter, each `coupling` at its neighbours")
        .def_static("pixels", [](const PupilGrid& grid, const py::object& support) {
            return CalibrationBasis::pixels(grid, to_image(support, "CalibrationBasis support", grid.size(), grid.size()));
        }, py::arg("grid"), py::arg("support"), "one function per pupil pixel where `support` > 0 (use the \"power_law\" prior)")
        .def("on_grid", &CalibrationBasis::on_grid, py::arg("grid"), "the same functions sampled on another grid of the same pupil")
        .def("map", [](const CalibrationBasis& b, const py::object& coefficients) {
            return b.map(to_vector(coefficients, "CalibrationBasis.map coefficients", b.size()));
        }, py::arg("coefficients"), "sum of c_j h_j on the pupil grid (a new array)")
        .def("project", [](const CalibrationBasis& b, const py::object& image) {
            return b.project(to_image(image, "CalibrationBasis.project image", b.grid().size(), b.grid().size()));
        }, py::arg("image"), "<h_j, image> for every function (the adjoint of map)")
        .def_property_readonly("grid", &CalibrationBasis::grid, "the pupil grid the functions are sampled on")
        .def_property_readonly("size", &CalibrationBasis::size, "the number of functions (coefficients per map)")
        .def("__len__", &CalibrationBasis::size)
        .def("__repr__", [](const CalibrationBasis& b) {
            return repr_of("CalibrationBasis", {{"size", repr_value(b.size())}, {"pupil_pixels", repr_value(b.grid().pixels_across())}});
        });

    py::class_<Calibration>(m, "ModelCalibration",
                            "Learns the instrument: fits the model's entrance log-amplitude and phase to images and their DM commands (L-BFGS).")
        .def(py::init([](const Model& model, const CalibrationBasis& basis, const Registration& registration, const CalibrationOptions& options) {
            return Calibration(model, basis, registration, options);
        }), py::arg("model"), py::arg("basis"), py::arg("registration"), py::arg("options") = CalibrationOptions{},
             "on a placed detector: images from that detector, compared at registration.dark_hole's pixels (e.g. Registration.coverable_region's)")
        .def(py::init([](const Model& model, const std::variant<std::string, CalibrationBasis>& basis, int refinement, const std::optional<CalibrationOptions>& options,
                         std::optional<double> phase_rms_rad, std::optional<double> log_amplitude_rms, std::optional<bool> fit_log_amplitude,
                         std::optional<int> max_iterations, std::optional<double> peak_photons, std::optional<double> read_noise_e,
                         std::optional<int> refine_iterations, const std::optional<std::string>& patch_propagation, const std::optional<Region>& fit_region) {
            CalibrationOptions o = options.value_or(CalibrationOptions{});
            if (phase_rms_rad) o.phase_rms_rad = *phase_rms_rad;
            if (log_amplitude_rms) o.log_amplitude_rms = *log_amplitude_rms;
            if (fit_log_amplitude) o.fit_log_amplitude = *fit_log_amplitude;
            if (max_iterations) o.max_iterations = *max_iterations;
            if (peak_photons) o.peak_photons = *peak_photons;
            if (read_noise_e) o.read_noise_e = *read_noise_e;
            if (refine_iterations) o.refine_iterations = *refine_iterations;
            if (patch_propagation) o.patch_propagation = patches_from(*patch_propagation);
            if (const auto* given = std::get_if<CalibrationBasis>(&basis)) return Calibration(model, *given, o, fit_region);
            const std::string& name = std::get<std::string>(basis);
            const Image support = (model.entrance_amplitude() > 0).cast<double>();
            if (name == "fine") return Calibration(model, CalibrationBasis::finer_than(model.dm(), support, refinement), o, fit_region);
            if (name == "dm") return Calibration(model, CalibrationBasis::influence_functions(model.dm(), support), o, fit_region);
            if (name == "pixels") {
                o.prior = CalibrationOptions::Prior::power_law;
                return Calibration(model, CalibrationBasis::pixels(model.pupil_grid(), support), o, fit_region);
            }
            detail::fail("ModelCalibration basis", "a CalibrationBasis, or \"fine\", \"dm\" or \"pixels\"", "\"", name, "\"");
        }), py::arg("model"), py::arg("basis") = "fine", py::arg("refinement") = 2, py::arg("options") = py::none(),
             py::arg("phase_rms_rad") = py::none(), py::arg("log_amplitude_rms") = py::none(), py::arg("fit_log_amplitude") = py::none(),
             py::arg("max_iterations") = py::none(), py::arg("peak_photons") = py::none(), py::arg("read_noise_e") = py::none(),
             py::arg("refine_iterations") = py::none(), py::arg("patch_propagation") = py::none(), py::arg("fit_region") = py::none(),
             "basis: a CalibrationBasis, or by name: Gaussians `refinement` times as dense as the DM's actuators (\"fine\"), the DM's "
             "influence functions (\"dm\"), or pupil pixels (\"pixels\", with the power-law prior); "
             "options: a CalibrationOptions (default: CalibrationOptions()); the keywords, when given, take precedence over it "
             "(refine_iterations: after a coarse search, search_first_on, the search's iterations at most on this model; "
             "patch_propagation: \"where_cheaper\", \"always\" or \"never\"; fit_region: the detector pixels compared, default all)")
        .def(py::init([](const Polychromatic& band, const CalibrationBasis& basis, const std::optional<CalibrationOptions>& options,
                         const std::string& sub_band_model) {
            const SubBandFit fit = sub_band_fit_from(sub_band_model);
            py::gil_scoped_release release;
            return Calibration(band, basis, options.value_or(CalibrationOptions{}), std::nullopt, fit);
        }), py::arg("band_model"), py::arg("basis"), py::arg("options") = py::none(), py::arg("sub_band_model") = "centre",
             "One set of maps fitted through every sub-band's model to a camera per sub-band: exposures are (command, cube) with a "
             "(sub-bands, rows, columns) cube; sub_band_model: each sub-band modelled at its centre (\"centre\") or at its wavelengths")
        .def(py::init([](const Polychromatic& band, const std::vector<Registration>& registrations, const CalibrationBasis& basis,
                         const std::optional<CalibrationOptions>& options) {
            py::gil_scoped_release release;
            return Calibration(band, registrations, basis, options.value_or(CalibrationOptions{}));
        }), py::arg("band_model"), py::arg("registrations"), py::arg("basis"), py::arg("options") = py::none(),
             "The same on a placed detector: each sub-band camera through its sub-band model's registration (sub_band_registrations; "
             "each modelled at its centre), the registrations' dark hole the pixels compared")
        .def_property_readonly("options", &Calibration::options, "the data weights, prior and search settings in use")
        .def_property_readonly("band_model", &Calibration::band_model, "over a band, the band with the calibrated aberrations")
        .def_property_readonly("cameras", &Calibration::camera_count, "images per exposure: 1, or one per sub-band")
        .def("search_first_on", [](Calibration& c, const Model& coarse, bool single_precision) {
            CalibrationOptions options = c.options();
            options.single_precision = single_precision;
            c.search_first_on(Calibration(coarse, c.basis().on_grid(coarse.pupil_grid()), options));
        }, py::arg("coarse_model"), py::arg("single_precision") = false,
             "makes calibrate() search first on `coarse_model` (the same optics on a coarser pupil grid, e.g. half the pixels), on this "
             "calibration's basis functions sampled there, then refine on this model; single_precision: the coarse search images in "
             "single precision (as [calibration] search_precision = \"single\" does)")
        .def("search_first_on", [](Calibration& c, const Polychromatic& coarse, const std::string& sub_band_model, bool single_precision) {
            CalibrationOptions options = c.options();
            options.single_precision = single_precision;
            c.search_first_on(Calibration(coarse, c.basis().on_grid(coarse.reference().pupil_grid()), options, std::nullopt,
                                          sub_band_fit_from(sub_band_model)));
        }, py::arg("coarse_band_model"), py::arg("sub_band_model") = "centre", py::arg("single_precision") = false,
             "the same over a band: search first on the band of a coarser model (with the sub-band model of this calibration)")
        .def_property_readonly("model", &Calibration::model, "the model with the calibrated aberrations")
        .def_property_readonly("basis", &Calibration::basis, "the functions the maps are sums of")
        .def_property_readonly("coefficients", &Calibration::coefficients)
        .def("__repr__", [](const Calibration& c) {
            return repr_of("ModelCalibration", {{"coefficients", repr_value(c.coefficients().size())},
                                                {"fit_log_amplitude", repr_value(c.options().fit_log_amplitude)},
                                                {"max_iterations", repr_value(c.options().max_iterations)}});
        })
        .def("calibrate", [](Calibration& c, const std::vector<std::pair<py::object, py::object>>& exposures, const py::object& progress) {
            std::vector<Exposure> e;
            const FocalGrid& grid = c.image_grid();
            for (const auto& [command, image] : exposures) {
                Vector a = to_vector(command, "ModelCalibration.calibrate command", c.model().actuator_count());
                if (c.camera_count() == 1) {
                    e.push_back({std::move(a), to_image(image, "ModelCalibration.calibrate image", grid.rows(), grid.cols())});
                } else {  // a cube, and the band's image its planes weighted by their light, as a camera per sub-band gives them
                    std::vector<Image> planes = to_images(image, "ModelCalibration.calibrate image", c.camera_count(), grid.rows(), grid.cols());
                    Image band = weighted_by_sub_band(c.band_model().band(), planes);
                    e.push_back({std::move(a), std::move(band), std::move(planes)});
                }
            }
            CalibrationReport r;
            const PythonProgress hook(progress);
            {
                py::gil_scoped_release release;
                r = c.calibrate(e, hook.as<CalibrationProgress>());
            }
            hook.rethrow();
            return r;
        }, py::arg("exposures"), py::arg("progress") = py::none(),
           "fits to [(command, image), …] (over a band each image a (sub-bands, rows, columns) cube); returns what the fit did (a "
           "CalibrationReport). progress: called with the best cost after each evaluation of the cost");

    py::class_<EstimationError>(m, "EstimationError", "An estimate against the true field: its relative error, with and without its global gain.")
        .def_readonly("relative", &EstimationError::relative, "‖Ê − E‖ / ‖E‖")
        .def_readonly("global_gain", &EstimationError::global_gain, "the complex factor κ minimising ‖κ·Ê − E‖ (pair-wise probing cannot see it)")
        .def_readonly("relative_after_global_gain", &EstimationError::relative_after_global_gain, "‖κ·Ê − E‖ / ‖E‖: the error in the estimate's shape")
        .def("__repr__", [](const EstimationError& e) {
            return repr_of("EstimationError", {{"relative", repr_value(e.relative)}, {"relative_after_global_gain", repr_value(e.relative_after_global_gain)},
                                               {"global_gain", repr_value(e.global_gain)}});
        });
    m.def("estimation_error", [](const FieldEstimate& e, const py::object& truth, const Region& region) {
        return estimation_error(e, to_field(truth, "estimation_error truth", region.grid().rows(), region.grid().cols()), region);
    }, py::arg("estimate"), py::arg("truth"), py::arg("region"), "Relative error of an estimate against the true detector field (an EstimationError).");
}

}  // namespace darkhole::python
