// The experiment room for Python: an `ExperimentSpec` read from a TOML file (with overrides), and `run_experiment`,
// the same run the `darkhole` program makes, returning its records and its summary.

#include "convert.hpp"
#include "darkhole/experiment/experiment.hpp"

namespace darkhole::python {

namespace {

/// A Python value as the TOML value of a `section.key=value` override.
std::string toml_value(const py::handle& value, const std::string& key) {
    if (py::isinstance<py::bool_>(value)) return value.cast<bool>() ? "true" : "false";
    if (py::isinstance<py::int_>(value) || py::isinstance<py::float_>(value)) {
        const std::string text = py::str(py::repr(value));
        if (text == "inf" || text == "-inf" || text == "nan") detail::fail(key, "a finite number", text);
        return text;
    }
    if (py::isinstance<py::str>(value)) return nlohmann::json(value.cast<std::string>()).dump();  // a quoted, escaped string
    if (py::isinstance<py::list>(value) || py::isinstance<py::tuple>(value)) {
        std::string out = "[";
        for (const py::handle& item : value) out += (out.size() > 1 ? ", " : "") + toml_value(item, key);
        return out + "]";
    }
    detail::fail(key, "a bool, a number, a string or a list of them", std::string(py::str(py::type::of(value).attr("__name__"))));
}

/// A JSON document as the Python objects `json.loads` makes of it.
py::object to_python(const nlohmann::json& j) { return py::module_::import("json").attr("loads")(j.dump()); }

/// `set`'s items as "section.key=value" overrides.
std::vector<std::string> overrides_of(const py::dict& set) {
    std::vector<std::string> overrides;
    for (const auto& [key, value] : set) {
        const std::string k = py::str(key);
        overrides.push_back(k + "=" + toml_value(value, k));
    }
    return overrides;
}

ExperimentSpec spec_from_file(const std::filesystem::path& path, const py::dict& set) { return spec_from_toml(ConfigFile(path, overrides_of(set))); }

/// A configuration from keywords, one per section: a dict of keys (a list of dicts for [[dm]] tables), written as TOML
/// and read by the same reader as a file, relative paths from the working folder.
ExperimentSpec spec_from_sections(const py::kwargs& sections) {
    std::string text;
    for (const auto& [name, section] : sections) {
        const std::string s = py::str(name);
        const auto table = [&](const py::handle& keys, const std::string& header) {
            if (!py::isinstance<py::dict>(keys)) detail::fail<ConfigError>(s, "a dict of the section's keys (a list of dicts for [[" + s + "]])",
                                                                           std::string(py::str(py::type::of(keys).attr("__name__"))));
            text += header + "\n";
            for (const auto& [key, value] : keys.cast<py::dict>()) {
                const std::string k = py::str(key);
                text += nlohmann::json(k).dump() + " = " + toml_value(value, s + "." + k) + "\n";
            }
        };
        if (py::isinstance<py::list>(section) || py::isinstance<py::tuple>(section)) {
            for (const py::handle& t : section) table(t, "[[" + s + "]]");
        } else {
            table(section, "[" + s + "]");
        }
    }
    return spec_from_toml(ConfigFile::from_text(text, std::filesystem::current_path() / "<keywords>", {}));
}

}  // namespace

void bind_experiment(py::module_& m) {
    py::class_<ExperimentSpec>(m, "ExperimentSpec",
                               "An experiment as data: the bench, the simulated truth, the dark hole, the probes, the loop and where its "
                               "images come from; read from a configuration file of the `darkhole` program (examples/configs/).")
        .def_static("from_toml", &spec_from_file, py::arg("path"), py::arg("set") = py::dict(),
                    "Reads and checks a TOML configuration; `set` overrides keys, e.g. {\"control.iterations\": 2} (as the "
                    "program's --set). A broken configuration raises darkhole.Error naming the file, the key and what was expected.")
        .def(py::init(&spec_from_sections),
             "An experiment from keywords, one per configuration section, e.g. ExperimentSpec(optics={\"pupil_pixels\": 64}, "
             "control={\"iterations\": 2}, dm=[{}, {\"distance_m\": 0.6}]); every key absent takes the program's default, and "
             "the keys are checked as a file's are.")
        .def(
            "set",
            [](ExperimentSpec& s, const std::string& key, const py::object& value) {
                // read again with the override, so that the new value is checked and everything that follows from it
                // (the model, the dark hole, the probes) follows; on an error the spec stays as it was
                s = spec_from_toml(ConfigFile::from_text(s.config_text, s.config_file, {key + "=" + toml_value(value, key)}));
            },
            py::arg("key"), py::arg("value"),
            "Changes one key, \"section.key\" or \"dm[2].key\" (as --set), and checks the experiment again; a wrong value raises "
            "darkhole.Error and leaves the spec as it was.")
        .def_property_readonly("config", [](const ExperimentSpec& s) { return py::module_::import("tomllib").attr("loads")(s.config_text); },
                               "The configuration as a dict of sections (overrides included): what `set` edits.")
        .def_property_readonly("config_text", [](const ExperimentSpec& s) { return s.config_text; }, "The configuration as TOML text.")
        .def_property_readonly("description", [](const ExperimentSpec& s) { return to_python(s.description); },
                               "The whole experiment, resolved (summary.json's \"configuration\").")
        .def_property_readonly("iterations", [](const ExperimentSpec& s) { return s.control.iterations; })
        .def_property_readonly("dark_hole", [](const ExperimentSpec& s) { return s.dark_hole; })
        .def_property_readonly("config_hash", [](const ExperimentSpec& s) { return s.config_hash; })
        .def("__repr__", [](const ExperimentSpec& s) {
            return "<darkhole.ExperimentSpec " + s.config_file.string() + ": " + std::to_string(s.dark_hole.count()) + " dark-hole pixels, " +
                   std::to_string(s.control.iterations) + " iterations, " + s.fpm_kind + (s.broadband() ? ", a band" : "") +
                   (s.dms.size() > 1 ? ", " + std::to_string(s.dms.size()) + " DMs" : "") + ">";
        });
    py::class_<ExperimentResult>(m, "ExperimentResult", "What a run produced: its records and summary.json's content.")
        .def_readonly("records", &ExperimentResult::records)
        .def_property_readonly("summary", [](const ExperimentResult& r) { return to_python(r.summary); })
        .def("__repr__", [](const ExperimentResult& r) {
            return "<darkhole.ExperimentResult " + std::to_string(r.records.size()) + " records>";
        });
    m.def(
        "run_experiment",
        [](const ExperimentSpec& spec, const std::filesystem::path& out, bool resume, bool checkpoint,
           std::optional<std::filesystem::path> cache_dir, py::object report) {
            RunOptions o;
            o.out = out;
            o.resume = resume;
            o.checkpoint = checkpoint;
            o.cache_dir = std::move(cache_dir);
            if (!report.is_none()) o.report = [report](const std::string& line) { report(line); };
            return run_experiment(spec, o);
        },
        py::arg("spec"), py::arg("out"), py::arg("resume") = false, py::arg("checkpoint") = true, py::arg("cache_dir") = py::none(),
        py::arg("report") = py::none(),
        "Runs the experiment as `darkhole run` does and writes its images, figures and summary.json into `out`; returns "
        "the records. `report` is called with each progress line; `cache_dir` keeps the Jacobian between runs.");
}

}  // namespace darkhole::python
