#pragma once
// Room `experiment`: an `ExperimentSpec` from a TOML file (toml++), read against a fixed schema. Every key has a
// default taken from the SPHERE reference bench; an unknown key or section, a wrong type or an out-of-range value is
// a `ConfigError` naming the file, the line, the key and what was expected. The shipped files are in
// examples/configs/; presets are such files, not code.

#include <toml++/toml.h>

#include <algorithm>
#include <array>
#include <cstdint>
#include <filesystem>
#include <fstream>
#include <initializer_list>
#include <iomanip>
#include <map>
#include <optional>
#include <set>
#include <span>
#include <sstream>
#include <string>
#include <vector>

#include "darkhole/experiment/detail/config_keys.hpp"
#include "darkhole/experiment/spec.hpp"
#include "darkhole/io/command_map_file.hpp"
#include "darkhole/io/fits.hpp"

namespace darkhole {

/// How a reading of a configuration took its keys (`describe_configuration` prints it): the sections with the keys
/// each accepts, and each key's type, default and accepted values as its reader saw them.
struct ConfigRecord {
    /// One key as read.
    struct Reading {
        /// "number", "integer", "boolean", "string", ...
        std::string type;
        /// The value an absent key takes.
        std::string fallback;
        /// What the reader accepts, as its error messages say it.
        std::string accepted;
    };
    /// The sections in the order they were first read (a [[dm]] table as "dm"), each with its keys.
    std::vector<std::pair<std::string, std::vector<std::string>>> sections;
    /// "section.key" and how it was first read.
    std::map<std::string, Reading> readings;

    /// Notes section `name` and the keys it accepts (the first time only).
    void section(std::string name, std::initializer_list<std::string_view> keys) {
        name = table_of(std::move(name));
        for (const auto& [known, _] : sections)
            if (known == name) return;
        sections.emplace_back(std::move(name), std::vector<std::string>(keys.begin(), keys.end()));
    }
    /// Notes how `key` of `section` was read (the first reading counts).
    void key(std::string section, const std::string& key, Reading reading) {
        readings.try_emplace(table_of(std::move(section)) + "." + key, std::move(reading));
    }

private:
    /// "dm[2]" as the table all [[dm]] entries share: "dm".
    static std::string table_of(std::string section) {
        if (const auto open = section.find('['); open != std::string::npos) section.resize(open);
        return section;
    }
};

/// A parsed configuration file with `--set key=value` overrides applied.
class ConfigFile {
public:
    /// Parses `path`, then applies each "section.key=value" of `overrides` (the value in TOML syntax).
    ConfigFile(std::filesystem::path path, const std::vector<std::string>& overrides) : path_(std::move(path)) {
        std::error_code ec;
        std::ifstream in(path_, std::ios::binary);
        if (!std::filesystem::is_regular_file(path_, ec) || !in) detail::fail<ConfigError>(path_.string(), "a readable TOML configuration file");
        std::ostringstream text;
        text << in.rdbuf();
        parse(text.str(), overrides);
    }
    /// A configuration given as TOML text, named `name` in messages (relative paths in it are relative to `name`'s
    /// folder), with `overrides` applied as by the constructor.
    static ConfigFile from_text(const std::string& text, std::filesystem::path name, const std::vector<std::string>& overrides) {
        ConfigFile cfg;
        cfg.path_ = std::move(name);
        cfg.parse(text, overrides);
        return cfg;
    }

    /// Notes every section and key the reading of this file takes into `record` (none: nullptr).
    void record_into(ConfigRecord* record) const { record_ = record; }
    /// Where readings are noted (nullptr: nowhere).
    [[nodiscard]] ConfigRecord* record() const { return record_; }

    /// The file's path (or the name given to `from_text`).
    [[nodiscard]] const std::filesystem::path& path() const { return path_; }
    /// The parsed table, overrides applied.
    [[nodiscard]] const toml::table& table() const { return table_; }
    /// The file's folder: relative paths in the configuration are relative to it.
    [[nodiscard]] std::filesystem::path folder() const { return path_.parent_path(); }

    /// The configuration as TOML text (overrides included), for the output folder and the configuration hash.
    [[nodiscard]] std::string text() const {
        std::ostringstream out;
        out << table_;
        return out.str();
    }

    /// Throws unless every top-level key is one of `sections` (each a table; those in `arrays` may also be an array
    /// of tables, [[name]]).
    void require_sections(std::initializer_list<std::string_view> sections, std::initializer_list<std::string_view> arrays = {}) const {
        for (auto&& [key, node] : table_) {
            const std::string name(key.str());
            if (std::find(sections.begin(), sections.end(), name) == sections.end())
                detail::fail<ConfigError>(where(node, name), "one of the sections " + join(sections), "an unknown key");
            const bool array = std::find(arrays.begin(), arrays.end(), name) != arrays.end();
            if (array && node.is_array_of_tables() && !node.as_array()->empty()) continue;
            if (!node.is_table())
                detail::fail<ConfigError>(where(node, name), array ? "a table [" + name + "] or tables [[" + name + "]]" : "a table [" + name + "]",
                                          type_name(node));
        }
    }
    /// The tables of section `name`: one for [name], each of [[name]], none if absent.
    [[nodiscard]] std::vector<const toml::table*> tables(const std::string& name) const {
        if (const toml::table* t = table_[name].as_table()) return {t};
        std::vector<const toml::table*> out;
        if (const toml::array* a = table_[name].as_array())
            for (const toml::node& n : *a) out.push_back(n.as_table());
        return out;
    }

    /// "file:line: key" for error messages.
    [[nodiscard]] std::string where(const toml::node& node, const std::string& key) const {
        std::ostringstream out;
        out << path_.string();
        if (node.source().begin.line > 0) out << ':' << node.source().begin.line;
        out << ": " << key;
        return out.str();
    }
    /// "file: key" for error messages without a line.
    [[nodiscard]] std::string where(const std::string& key) const { return path_.string() + ": " + key; }

    /// Names joined with commas, for messages.
    static std::string join(std::span<const std::string_view> names) {
        std::string out;
        for (auto n : names) out += (out.empty() ? "" : ", ") + std::string(n);
        return out;
    }
    /// The same for a list written in place.
    static std::string join(std::initializer_list<std::string_view> names) { return join(std::span(names.begin(), names.size())); }
    /// "a table", "a string", ...: a node's type for messages.
    static std::string type_name(const toml::node& node) {
        switch (node.type()) {
            case toml::node_type::table: return "a table";
            case toml::node_type::array: return "an array";
            case toml::node_type::string: return "a string";
            case toml::node_type::integer: return "an integer";
            case toml::node_type::floating_point: return "a number";
            case toml::node_type::boolean: return "a boolean";
            default: return "a date or time";
        }
    }

private:
    ConfigFile() = default;
    void parse(const std::string& text, const std::vector<std::string>& overrides) {
        const std::string source = path_.string();
        try {
            table_ = toml::parse(text, source);
        } catch (const toml::parse_error& e) {
            std::ostringstream where;
            where << source << ':' << e.source().begin.line;
            detail::fail<ConfigError>(where.str(), "valid TOML: ", e.description());
        }
        for (const auto& o : overrides) apply_override(o);
    }
    // "section.key=value", or "section[n].key=value" for the n-th [[section]] table (from 1): n one past the last adds
    // a table, a single [section] becomes [[section]], and an absent section counts as one table of defaults.
    void apply_override(const std::string& assignment) {
        const auto eq = assignment.find('=');
        const auto dot = assignment.find('.');
        if (eq == std::string::npos || dot == std::string::npos || dot > eq)
            detail::fail<ConfigError>("--set " + assignment, "section.key=value or section[n].key=value");
        std::string section = trim(assignment.substr(0, dot));
        const std::string key = trim(assignment.substr(dot + 1, eq - dot - 1));
        toml::table parsed;
        try {
            parsed = toml::parse("value = " + assignment.substr(eq + 1), std::string_view("--set"));
        } catch (const toml::parse_error& e) {
            detail::fail<ConfigError>("--set " + assignment, "a TOML value after '=': ", e.description());
        }
        toml::table* target = nullptr;
        if (const auto open = section.find('['); open != std::string::npos) {
            const auto close = section.find(']', open);
            std::size_t n = 0;
            const std::string digits = close == std::string::npos ? "" : section.substr(open + 1, close - open - 1);
            const bool number = !digits.empty() && digits.size() < 4 && std::all_of(digits.begin(), digits.end(), [](char c) { return c >= '0' && c <= '9'; });
            if (number) n = std::stoul(digits);
            if (!number || n == 0 || close + 1 != section.size())
                detail::fail<ConfigError>("--set " + assignment, "section[n].key=value with n a table number from 1");
            section = trim(section.substr(0, open));
            target = table_of_array(section, n, assignment);
        } else {
            target = table_[section].as_table();
            if (toml::array* tables = table_[section].as_array(); !target && tables && tables->size() == 1 && tables->is_array_of_tables())
                target = (*tables)[0].as_table();
            if (!target && table_[section].is_array_of_tables())
                detail::fail<ConfigError>("--set " + assignment, "a table number, " + section + "[n]." + key + ", since the configuration has [[" + section + "]] tables");
            if (!target) {
                table_.insert_or_assign(section, toml::table{});
                target = table_[section].as_table();
            }
        }
        parsed["value"].node()->visit([&](auto&& value) { target->insert_or_assign(key, value); });
    }
    // The n-th table of [[section]] (a lone [section] is the first), or a new one after the last.
    toml::table* table_of_array(const std::string& section, std::size_t n, const std::string& assignment) {
        if (toml::table* single = table_[section].as_table()) {
            toml::array tables;
            tables.push_back(std::move(*single));
            table_.insert_or_assign(section, std::move(tables));
        } else if (!table_.contains(section)) {  // absent: one table of defaults (the default DM), as the reader sees it
            toml::array tables;
            tables.push_back(toml::table{});
            table_.insert_or_assign(section, std::move(tables));
        }
        toml::array* tables = table_[section].as_array();
        if (!tables || !(tables->empty() || tables->is_array_of_tables()))
            detail::fail<ConfigError>("--set " + assignment, "[" + section + "] or [[" + section + "]] tables in the configuration");
        if (n > tables->size() + 1)
            detail::fail<ConfigError>("--set " + assignment, "a table number up to " + std::to_string(tables->size() + 1) + " (the configuration has " +
                                                                 std::to_string(tables->size()) + " [[" + section + "]]; one more adds a table)");
        if (n == tables->size() + 1) tables->push_back(toml::table{});
        return (*tables)[n - 1].as_table();
    }
    static std::string trim(std::string s) {
        const auto first = s.find_first_not_of(" \t"), last = s.find_last_not_of(" \t");
        return first == std::string::npos ? std::string() : s.substr(first, last - first + 1);
    }

    std::filesystem::path path_;
    toml::table table_;
    mutable ConfigRecord* record_ = nullptr;
};

/// One [section] of a `ConfigFile`, read key by key with defaults, types and ranges checked.
class ConfigSection {
public:
    /// The section `name` (absent: every key takes its default); a key not in `keys` is an error.
    ConfigSection(const ConfigFile& file, std::string name, std::initializer_list<std::string_view> keys)
        : ConfigSection(file, name, file.table()[name].as_table(), keys) {}
    /// The table `table` of the file, named `name` in messages (e.g. "dm[2]" for the second [[dm]]).
    ConfigSection(const ConfigFile& file, std::string name, const toml::table* table, std::initializer_list<std::string_view> keys)
        : file_(file), name_(std::move(name)) {
        if (ConfigRecord* r = file.record()) r->section(name_, keys);
        if (const toml::table* t = table) {
            table_ = t;
            for (auto&& [key, node] : *t) {
                const std::string k(key.str());
                if (std::find(keys.begin(), keys.end(), k) == keys.end())
                    detail::fail<ConfigError>(file.where(node, name_ + "." + k), "one of the keys " + ConfigFile::join(keys),
                                              "an unknown key");
            }
        }
    }

    /// Whether the section has `key`.
    [[nodiscard]] bool has(const std::string& key) const { return node(key) != nullptr; }

    /// A number (integers accepted) satisfying `ok`, described by `expected`.
    template <class Ok>
    [[nodiscard]] double number(const std::string& key, double fallback, Ok ok, std::string_view expected) const {
        note(key, "number", format(fallback), expected);
        const toml::node* n = node(key);
        if (!n) return fallback;
        std::optional<double> v;
        if (n->is_integer()) v = static_cast<double>(n->as_integer()->get());
        if (n->is_floating_point()) v = n->as_floating_point()->get();
        if (!v) detail::fail<ConfigError>(where(*n, key), expected, ConfigFile::type_name(*n));
        if (!std::isfinite(*v) || !ok(*v)) detail::fail<ConfigError>(where(*n, key), expected, *v);
        return *v;
    }
    /// An integer satisfying `ok`, described by `expected`.
    template <class Ok>
    [[nodiscard]] std::int64_t integer(const std::string& key, std::int64_t fallback, Ok ok, std::string_view expected) const {
        note(key, "integer", std::to_string(fallback), expected);
        const toml::node* n = node(key);
        if (!n) return fallback;
        if (!n->is_integer()) detail::fail<ConfigError>(where(*n, key), expected, ConfigFile::type_name(*n));
        const std::int64_t v = n->as_integer()->get();
        if (!ok(v)) detail::fail<ConfigError>(where(*n, key), expected, v);
        return v;
    }
    /// A boolean.
    [[nodiscard]] bool boolean(const std::string& key, bool fallback) const {
        note(key, "boolean", fallback ? "true" : "false", "true or false");
        const toml::node* n = node(key);
        if (!n) return fallback;
        if (!n->is_boolean()) detail::fail<ConfigError>(where(*n, key), "true or false", ConfigFile::type_name(*n));
        return n->as_boolean()->get();
    }
    /// One of `choices`.
    [[nodiscard]] std::string choice(const std::string& key, std::string fallback, std::initializer_list<std::string_view> choices) const {
        return choice(key, std::move(fallback), std::span(choices.begin(), choices.size()));
    }
    /// The same with the choices in a table (an enum's names).
    [[nodiscard]] std::string choice(const std::string& key, std::string fallback, std::span<const std::string_view> choices) const {
        const std::string expected = "one of " + ConfigFile::join(choices);
        note(key, "string", "\"" + fallback + "\"", expected);
        const toml::node* n = node(key);
        if (!n) return fallback;
        if (!n->is_string()) detail::fail<ConfigError>(where(*n, key), expected, ConfigFile::type_name(*n));
        const std::string v = n->as_string()->get();
        if (std::find(choices.begin(), choices.end(), v) == choices.end())
            detail::fail<ConfigError>(where(*n, key), expected, "\"" + v + "\"");
        return v;
    }
    /// A path to an existing file, relative to the configuration's folder; empty if the key is absent.
    [[nodiscard]] std::optional<std::filesystem::path> file(const std::string& key) const {
        note(key, "file name", "none", "an existing file, relative to the configuration's folder");
        const toml::node* n = node(key);
        if (!n) return std::nullopt;
        if (!n->is_string()) detail::fail<ConfigError>(where(*n, key), "a file name", ConfigFile::type_name(*n));
        std::filesystem::path p = n->as_string()->get();
        if (p.is_relative()) p = file_.folder() / p;
        std::error_code ec;
        if (!std::filesystem::is_regular_file(p, ec)) detail::fail<ConfigError>(where(*n, key), "an existing file", p.string());
        return p;
    }
    /// A folder's path, relative to the configuration's folder (it need not exist yet); empty if the key is absent.
    [[nodiscard]] std::optional<std::filesystem::path> folder(const std::string& key) const {
        note(key, "folder name", "none", "a folder, relative to the configuration's folder");
        const toml::node* n = node(key);
        if (!n) return std::nullopt;
        if (!n->is_string() || n->as_string()->get().empty()) detail::fail<ConfigError>(where(*n, key), "a folder name", ConfigFile::type_name(*n));
        std::filesystem::path p = n->as_string()->get();
        if (p.is_relative()) p = file_.folder() / p;
        return p;
    }
    /// The file `key` names; an error if the key is absent (`why` says when it is needed).
    [[nodiscard]] std::filesystem::path required_file(const std::string& key, std::string_view why) const {
        auto p = file(key);
        if (!p) detail::fail<ConfigError>(file_.where(name_ + "." + key), std::string("a FITS file name ") + std::string(why), "nothing");
        return *p;
    }
    /// Pairs of integers [[a, b], …], each satisfying `ok`.
    template <class Ok>
    [[nodiscard]] std::vector<std::pair<int, int>> pairs(const std::string& key, std::vector<std::pair<int, int>> fallback, Ok ok,
                                                         std::string_view expected) const {
        std::string shown = "[";
        for (const auto& [a, b] : fallback) shown += (shown.size() > 1 ? ", [" : "[") + std::to_string(a) + ", " + std::to_string(b) + "]";
        note(key, "array of [integer, integer]", shown + "]", expected);
        const toml::node* n = node(key);
        if (!n) return fallback;
        const toml::array* a = n->as_array();
        if (!a) detail::fail<ConfigError>(where(*n, key), expected, ConfigFile::type_name(*n));
        std::vector<std::pair<int, int>> out;
        for (const toml::node& item : *a) {
            const toml::array* pair = item.as_array();
            if (!pair || pair->size() != 2 || !(*pair)[0].is_integer() || !(*pair)[1].is_integer())
                detail::fail<ConfigError>(where(item, key), expected, "an entry that is not [integer, integer]");
            const auto first = (*pair)[0].as_integer()->get(), second = (*pair)[1].as_integer()->get();
            if (!ok(first, second)) detail::fail<ConfigError>(where(item, key), expected, "[", first, ", ", second, "]");
            out.emplace_back(static_cast<int>(first), static_cast<int>(second));
        }
        return out;
    }

    /// Rows of `width` numbers [[a, b, …], …] (integers accepted), each row satisfying `ok`.
    template <class Ok>
    [[nodiscard]] std::vector<std::vector<double>> number_rows(const std::string& key, std::size_t width, Ok ok, std::string_view expected) const {
        note(key, "array of rows of " + std::to_string(width) + " numbers", "[]", expected);
        const toml::node* n = node(key);
        if (!n) return {};
        const toml::array* a = n->as_array();
        if (!a) detail::fail<ConfigError>(where(*n, key), expected, ConfigFile::type_name(*n));
        std::vector<std::vector<double>> out;
        for (const toml::node& item : *a) {
            const toml::array* row = item.as_array();
            if (!row || row->size() != width) detail::fail<ConfigError>(where(item, key), expected, "an entry that is not " + std::to_string(width) + " numbers");
            std::vector<double> values;
            for (const toml::node& v : *row) {
                if (!v.is_number()) detail::fail<ConfigError>(where(v, key), expected, ConfigFile::type_name(v));
                values.push_back(v.is_integer() ? static_cast<double>(v.as_integer()->get()) : v.as_floating_point()->get());
            }
            if (!std::all_of(values.begin(), values.end(), [](double v) { return std::isfinite(v); }) || !ok(values)) {
                std::ostringstream got;
                for (std::size_t i = 0; i < values.size(); ++i) got << (i ? ", " : "[") << values[i];
                detail::fail<ConfigError>(where(item, key), expected, got.str() + "]");
            }
            out.push_back(std::move(values));
        }
        return out;
    }

    /// A flat array of numbers [a, b, …] (integers accepted), each satisfying `ok`.
    template <class Ok>
    [[nodiscard]] std::vector<double> numbers(const std::string& key, Ok ok, std::string_view expected) const {
        note(key, "array of numbers", "[]", expected);
        const toml::node* n = node(key);
        if (!n) return {};
        const toml::array* a = n->as_array();
        if (!a) detail::fail<ConfigError>(where(*n, key), expected, ConfigFile::type_name(*n));
        std::vector<double> out;
        for (const toml::node& v : *a) {
            if (!v.is_number()) detail::fail<ConfigError>(where(v, key), expected, ConfigFile::type_name(v));
            const double value = v.is_integer() ? static_cast<double>(v.as_integer()->get()) : v.as_floating_point()->get();
            if (!std::isfinite(value) || !ok(value)) detail::fail<ConfigError>(where(v, key), expected, std::to_string(value));
            out.push_back(value);
        }
        return out;
    }

    /// Throws a `ConfigError` for `key` of this section.
    [[noreturn]] void fail(const std::string& key, std::string_view expected, const std::string& got) const {
        const toml::node* n = node(key);
        detail::fail<ConfigError>(n ? where(*n, key) : file_.where(name_ + "." + key), expected, got);
    }

    /// A default as the description shows it: up to 10 significant digits.
    [[nodiscard]] static std::string format(double v) {
        std::ostringstream out;
        out << std::setprecision(10) << v;
        return out.str();
    }

private:
    [[nodiscard]] const toml::node* node(const std::string& key) const { return table_ ? table_->get(key) : nullptr; }
    void note(const std::string& key, std::string type, std::string fallback, std::string_view accepted) const {
        if (ConfigRecord* r = file_.record()) r->key(name_, key, {std::move(type), std::move(fallback), std::string(accepted)});
    }
    [[nodiscard]] std::string where(const toml::node& n, const std::string& key) const { return file_.where(n, name_ + "." + key); }

    const ConfigFile& file_;
    std::string name_;
    const toml::table* table_ = nullptr;
};

namespace detail::toml_spec {

using json = nlohmann::json;
using Section = ConfigSection;

constexpr auto positive = [](double v) { return v > 0; };
constexpr auto non_negative = [](double v) { return v >= 0; };

inline Image pupil_map(const Section& s, const PupilGrid& grid, const std::string& kind, json& d) {
    if (kind == "circular") return circular_aperture(grid);
    if (kind == "vlt") return vlt_pupil(grid);
    const std::filesystem::path f = s.required_file("file", "(pupil kind = \"fits\")");
    d["file_digest"] = detail::file_digest(f);
    return transmission_map(read_fits_image(f, grid.size(), grid.size()), grid, f.string());
}

/// Power-law aberration screens from a section's phase_rms_nm, amplitude_rms, power_law and seed (the phase's seed;
/// the amplitude's is seed + 1), described into `d`.
inline Aberrations generated_aberrations(const Section& s, const PupilGrid& grid, const Image& pupil, double wavelength_m, json& d) {
    const double phase_nm = s.number("phase_rms_nm", sphere::ncpa_rms_m * 1e9, non_negative, "a non-negative rms in nm");
    const double amplitude = s.number("amplitude_rms", sphere::amplitude_rms, [](double v) { return v >= 0 && v < 1; },
                                      "an rms amplitude fraction in [0, 1)");
    const double power = s.number("power_law", 2.0, [](double v) { return v >= 0 && v <= 6; }, "a PSD power-law index in [0, 6]");
    const auto seed = static_cast<std::uint64_t>(s.integer("seed", 1, [](auto v) { return v >= 0; }, "a non-negative seed"));
    // on a grid wider than the pupil (a DM out of the pupil) the screens are drawn on the pupil-sized grid and placed at
    // its centre, so a seed gives the same aberrations whatever room the array leaves around the pupil
    const int across = grid.pixels_across(), at = (grid.size() - across) / 2;
    const PupilGrid drawn(across, grid.diameter_m());
    const Image drawn_pupil = pupil.block(at, at, across, across);
    const auto placed = [&](const Image& map) {
        Image out = Image::Zero(grid.size(), grid.size());
        out.block(at, at, across, across) = map;
        return out;
    };
    Aberrations truth;
    if (phase_nm > 0) truth.phase = placed(phase_aberration(drawn, drawn_pupil, phase_nm * 1e-9, wavelength_m, {.power_law = power, .seed = seed}));
    if (amplitude > 0) truth.log_amplitude = placed(amplitude_aberration(drawn, drawn_pupil, amplitude, {.power_law = power, .seed = seed + 1}));
    // a tip-tilt loop holds the star on the mask (SPHERE's DTTS): without it, the screen's tilt moves the star off the
    // mask and the satellite spots with it
    const bool tip_tilt_removed = s.boolean("remove_tip_tilt", false);
    if (tip_tilt_removed && phase_nm > 0) truth.phase = without_tip_tilt(grid, pupil, truth.phase);
    d.update({{"phase_rms_nm", phase_nm}, {"amplitude_rms", amplitude}, {"power_law", power}, {"seed", seed}, {"remove_tip_tilt", tip_tilt_removed}});
    return truth;
}

/// Photon, read and background noise from a section's keys (`seed_key` names the noise's seed), described into `d`.
inline NoiseOptions noise_options(const Section& s, const std::string& seed_key, json& d) {
    NoiseOptions noise;
    noise.peak_photons_per_second = s.number("photons_per_second", 0.0, non_negative, "a non-negative flux (0: no noise)");
    noise.exposure_s = s.number("exposure_s", sphere::exposure_s, positive, "a positive exposure time in s");
    noise.read_noise_e = s.number("read_noise_e", 0.0, non_negative, "a non-negative read noise in e- rms");
    noise.background_e_per_s = s.number("background_e_per_s", 0.0, non_negative, "a non-negative background in e-/s/pixel");
    noise.seed = static_cast<std::uint64_t>(s.integer(seed_key, 101, [](auto v) { return v >= 0; }, "a non-negative seed"));
    d.update({{"photons_per_second", noise.peak_photons_per_second}, {"exposure_s", noise.exposure_s},
              {"read_noise_e", noise.read_noise_e}, {"background_e_per_s", noise.background_e_per_s}, {seed_key, noise.seed}});
    return noise;
}

/// A simulated bench's drift from `s`: drift_nm (the actuators'), drift_wavefront_nm, drift_log_amplitude (the entrance
/// aberrations', each per sqrt(image)), drift_power_law and drift_seed; recorded in `d`.
inline DriftOptions drift_options(const Section& s, double actuator_nm, json& d) {
    DriftOptions drift;
    drift.actuator_m_per_sqrt_image = s.number("drift_nm", actuator_nm, [](double v) { return v >= 0 && v < 100; },
                                               "a drift of 0 to 100 nm per actuator per image (a random walk: nm per square root of an image)") * 1e-9;
    drift.seed = static_cast<std::uint64_t>(s.integer("drift_seed", 7, [](auto v) { return v >= 0; }, "a non-negative seed"));
    drift.wavefront_m_per_sqrt_image = s.number("drift_wavefront_nm", 0.0, [](double v) { return v >= 0 && v < 100; },
                                                "a drift of 0 to 100 nm rms of the entrance wavefront per sqrt(image)") * 1e-9;
    drift.log_amplitude_per_sqrt_image = s.number("drift_log_amplitude", 0.0, [](double v) { return v >= 0 && v < 0.1; },
                                                  "a drift of 0 to 0.1 rms of the entrance log-amplitude per sqrt(image)");
    drift.power_law = s.number("drift_power_law", 2.0, [](double v) { return v >= 0 && v <= 10; },
                               "an exponent from 0 to 10 (the aberration steps' PSD falls as f^-power_law)");
    d.update({{"drift_nm_per_sqrt_image", drift.actuator_m_per_sqrt_image * 1e9}, {"drift_seed", drift.seed},
              {"drift_wavefront_nm_per_sqrt_image", drift.wavefront_m_per_sqrt_image * 1e9},
              {"drift_log_amplitude_per_sqrt_image", drift.log_amplitude_per_sqrt_image}, {"drift_power_law", drift.power_law}});
    return drift;
}

}  // namespace detail::toml_spec

/// Reads and checks the whole configuration (FITS maps included) and builds the experiment's spec: a broken
/// configuration is refused before anything is written.
inline ExperimentSpec spec_from_toml(const ConfigFile& cfg) {
    using namespace detail::toml_spec;
    using json = nlohmann::json;
    cfg.require_sections({"optics", "pupil", "apodizer", "fpm", "lyot_stop", "detector", "dm", "aberrations", "dark_hole",
                          "probes", "estimator", "control", "calibration", "noise", "instrument", "simulated_bench", "command_map",
                          "centring", "calibration_frames", "maintenance"},
                         {"dm"});
    json model, all;

    // [instrument] first: a bench behind files has no truth to describe
    const Section inst_s(cfg, "instrument", {"kind", "outbox", "inbox", "timeout_s"});
    InstrumentSettings instrument;
    instrument.kind = inst_s.choice("kind", "simulated", {"simulated", "files"});
    for (const char* key : {"outbox", "inbox", "timeout_s"})
        if (!instrument.files() && inst_s.has(key)) inst_s.fail(key, "this key only with kind = \"files\"", "kind = \"simulated\"");
    if (instrument.files()) {
        for (const char* section : {"aberrations", "noise"})
            if (const toml::node* node = cfg.table().get(section))
                detail::fail<ConfigError>(cfg.where(*node, section), std::string("no [") + section + "] with [instrument] kind = \"files\" (it describes a "
                                          "simulation's truth; the bench's images are the truth here, and darkhole simulate-bench reads its own "
                                          "in [simulated_bench])", "a [" + std::string(section) + "] section");
        const auto outbox = inst_s.folder("outbox"), inbox = inst_s.folder("inbox");
        if (!outbox) inst_s.fail("outbox", "the folder the commands are written to, with kind = \"files\"", "nothing");
        if (!inbox) inst_s.fail("inbox", "the folder the bench's images arrive in, with kind = \"files\"", "nothing");
        instrument.outbox = *outbox;
        instrument.inbox = *inbox;
        instrument.timeout_s = inst_s.number("timeout_s", 60.0, [](double v) { return v > 0 && v <= 1e6; }, "a timeout in (0, 1e6] s");
    } else if (const toml::node* node = cfg.table().get("simulated_bench")) {
        detail::fail<ConfigError>(cfg.where(*node, "simulated_bench"), "[simulated_bench] only with [instrument] kind = \"files\"",
                                  "kind = \"simulated\"");
    }
    all["instrument"] = {{"kind", instrument.kind}};
    if (instrument.files())
        all["instrument"].update({{"outbox", instrument.outbox.string()}, {"inbox", instrument.inbox.string()}, {"timeout_s", instrument.timeout_s}});

    const Section optics(cfg, "optics", {"wavelength_nm", "diameter_m", "pupil_pixels", "bandwidth_nm", "bandwidth_fraction", "wavelengths",
                                         "beam_diameter_m", "sampling_check"});
    const double wavelength_m = optics.number("wavelength_nm", sphere::wavelength_m * 1e9, positive, "a positive wavelength in nm") * 1e-9;
    if (optics.has("bandwidth_nm") && optics.has("bandwidth_fraction"))
        optics.fail("bandwidth_fraction", "either bandwidth_nm or bandwidth_fraction, not both", "both");
    // the band as a fraction of the wavelength, kept exact when given so (bandwidth_nm / wavelength_nm rounds)
    const double fraction = optics.number("bandwidth_fraction", 0.0, [](double v) { return v >= 0 && v <= 0.5; },
                                          "a band width from 0 (monochromatic) to 0.5 of the wavelength");
    const double bandwidth_nm = optics.has("bandwidth_fraction")
                                    ? fraction * wavelength_m * 1e9
                                    : optics.number("bandwidth_nm", 0.0, [wavelength_m](double v) { return v >= 0 && v <= 0.5 * wavelength_m * 1e9; },
                                                    "a band width in nm from 0 (monochromatic) to half the wavelength");
    const double fractional_bandwidth = optics.has("bandwidth_fraction") ? fraction : bandwidth_nm * 1e-9 / wavelength_m;
    const bool sampling_check = optics.boolean("sampling_check", false);
    if (sampling_check && bandwidth_nm == 0)
        optics.fail("sampling_check", "false in monochromatic light (it images the final command with twice the wavelengths of a band)", "true");
    // [control] subbands is read here: the band (and so the Jacobian's key) depends on it
    const Section ctl_s(cfg, "control", {"regularization", "modes", "tikhonov", "schedule", "gain", "iterations", "relinearize_every", "model_steps", "model_iterations",
                                         "max_rising", "max_rise_factor", "stroke_limit_nm", "step_limit_nm", "subbands",
                                         "spatial_weights", "jacobian_model", "method", "adjoint_tolerance", "adjoint_iterations"});
    const int subbands = static_cast<int>(ctl_s.integer("subbands", 1, [bandwidth_nm](auto v) { return v >= 1 && v <= 100 && (v == 1 || bandwidth_nm > 0); },
                                                        "1 to 100 sub-bands (more than 1 only with [optics] bandwidth_nm above 0)"));
    const int wavelengths = static_cast<int>(optics.integer("wavelengths", bandwidth_nm > 0 ? 2 * subbands + 1 : 1,
                                                            [&](auto v) { return bandwidth_nm > 0 ? v >= subbands && v <= 1000 : v == 1; },
                                                            bandwidth_nm > 0 ? "at least one simulated wavelength per sub-band ([control] subbands), at most 1000"
                                                                             : "1 in monochromatic light (bandwidth_nm = 0)"));
    const double diameter_m = optics.number("diameter_m", sphere::diameter_m, positive, "a positive pupil diameter in m");
    const int pupil_pixels = static_cast<int>(optics.integer("pupil_pixels", 256, [](auto v) { return v >= 32 && v <= 4096; },
                                                             "an integer number of pixels across the pupil in [32, 4096]"));
    model["optics"] = {{"wavelength_m", wavelength_m}, {"diameter_m", diameter_m}, {"pupil_pixels", pupil_pixels}};
    if (bandwidth_nm > 0) model["band"] = {{"bandwidth_nm", bandwidth_nm}, {"subbands", subbands}, {"weights", "light of a flat spectrum"}};
    // [dm], or one [[dm]] per DM in command order (the light meets them in the order of their distances); the first
    // is the one in the pupil the Lyot stop's patches follow
    std::vector<const toml::table*> dm_tables = cfg.tables("dm");
    if (dm_tables.empty()) dm_tables.push_back(nullptr);
    std::vector<DmGeometry> dms;
    std::vector<double> distances;
    std::vector<DmControlOptions> dm_control;
    for (std::size_t i = 0; i < dm_tables.size(); ++i) {
        const std::string name = dm_tables.size() == 1 ? "dm" : "dm[" + std::to_string(i + 1) + "]";
        const Section dm_s(cfg, name, dm_tables[i], {"actuators_across", "pitch", "coupling", "support_radius", "active_margin", "dead_actuators",
                                                     "distance_m", "efc_weight", "stroke_limit_nm", "step_limit_nm"});
        DmGeometry g;
        g.actuators_across = static_cast<int>(dm_s.integer("actuators_across", g.actuators_across, [](auto v) { return v >= 2 && v <= 200; },
                                                           "an integer number of actuators across in [2, 200]"));
        g.pitch = dm_s.number("pitch", g.pitch, positive, "a positive actuator pitch in units of D");
        g.coupling = dm_s.number("coupling", g.coupling, [](double v) { return v > 0 && v < 1; }, "an inter-actuator coupling in (0, 1)");
        g.support_radius = dm_s.number("support_radius", g.support_radius, [](double v) { return v >= 1; }, "a support of at least 1 pitch");
        g.active_margin = dm_s.number("active_margin", g.active_margin, non_negative, "a non-negative margin in pitches");
        const int across = g.actuators_across;
        const auto dead = dm_s.pairs("dead_actuators", {}, [across](auto r, auto c) { return r >= 0 && r < across && c >= 0 && c < across; },
                                     "[row, column] pairs on the actuator grid");
        json dead_json = json::array();
        for (auto [row, col] : dead) {
            g.dead.push_back({row * across + col, 0.0});
            dead_json.push_back({row, col});
        }
        const double distance = dm_s.number("distance_m", 0.0, [](double v) { return std::abs(v) <= 100; }, "a distance from the pupil plane in m, at most 100");
        DmControlOptions c;
        c.weight = dm_s.number("efc_weight", 1.0, positive, "a positive weight");
        c.stroke_limit_m = dm_s.number("stroke_limit_nm", 0.0, non_negative, "a non-negative stroke limit in nm (0: [control]'s)") * 1e-9;
        c.step_limit_m = dm_s.number("step_limit_nm", 0.0, non_negative, "a non-negative step limit in nm (0: [control]'s)") * 1e-9;
        json d = {{"actuators_across", across}, {"pitch", g.pitch}, {"coupling", g.coupling}, {"support_radius", g.support_radius},
                  {"active_margin", g.active_margin}, {"dead_actuators", dead_json}};
        if (dm_tables.size() == 1 && distance == 0.0) {
            model["dm"] = d;  // one DM in the pupil: described (and its Jacobian keyed) as before there were several
        } else {
            d["distance_m"] = distance;
            model["dm"].push_back(d);
            all["dm_control"].push_back({{"efc_weight", c.weight}, {"stroke_limit_nm", c.stroke_limit_m * 1e9}, {"step_limit_nm", c.step_limit_m * 1e9}});
        }
        dms.push_back(std::move(g));
        distances.push_back(distance);
        dm_control.push_back(c);
    }
    const bool out_of_pupil = std::any_of(distances.begin(), distances.end(), [](double z) { return z != 0.0; });
    const double beam_diameter_m = optics.number("beam_diameter_m", 0.0, [out_of_pupil](double v) { return out_of_pupil ? v > 0 && v <= 10 : v >= 0 && v <= 10; },
                                                 out_of_pupil ? "a positive beam diameter on the DMs in m (a DM has distance_m other than 0)"
                                                              : "a beam diameter on the DMs in m, at most 10");
    if (out_of_pupil && beam_diameter_m == 0.0)
        optics.fail("beam_diameter_m", "a positive beam diameter on the DMs in m (a DM has distance_m other than 0)", "none");
    // a DM out of the pupil spreads light past the pupil's edge: the array keeps it, for the longest wavelength
    int grid_pixels = pupil_pixels;
    for (double z : distances)
        if (z != 0.0)
            grid_pixels = std::max(grid_pixels, pupil_pixels + 2 * FresnelPropagator::margin_pixels(beam_diameter_m / pupil_pixels,
                                                                                                     wavelength_m + 0.5 * bandwidth_nm * 1e-9, z));
    if (grid_pixels > 8192) optics.fail("beam_diameter_m", "a beam and DM distances whose propagation fits in 8192 pixels", std::to_string(grid_pixels));
    if (out_of_pupil) model["optics"].update({{"beam_diameter_m", beam_diameter_m}, {"pupil_grid_pixels", grid_pixels}});
    const DmGeometry& dm = dms.front();
    const PupilGrid grid(pupil_pixels, diameter_m, grid_pixels);

    const Section pupil_s(cfg, "pupil", {"kind", "file"});
    const std::string pupil_kind = pupil_s.choice("kind", "circular", {"circular", "vlt", "fits"});
    model["pupil"] = {{"kind", pupil_kind}};
    const Image pupil = pupil_map(pupil_s, grid, pupil_kind, model["pupil"]);

    const Section fpm_s(cfg, "fpm", {"kind", "radius_lambda_d", "pixels_per_lambda_d", "charge"});
    const std::string fpm_kind = fpm_s.choice("kind", "opaque_disk", {"opaque_disk", "vortex", "four_quadrant"});
    const bool disk = fpm_kind == "opaque_disk";
    for (const char* key : {"radius_lambda_d", "pixels_per_lambda_d"})
        if (!disk && fpm_s.has(key)) fpm_s.fail(key, "this key only with kind = \"opaque_disk\"", "kind = \"" + fpm_kind + "\"");
    if (fpm_kind != "vortex" && fpm_s.has("charge")) fpm_s.fail("charge", "a charge only with kind = \"vortex\"", "kind = \"" + fpm_kind + "\"");
    const OpaqueDisk fpm(fpm_s.number("radius_lambda_d", sphere::fpm_radius_lambda_d(), positive, "a positive radius in λ/D"),
                         fpm_s.number("pixels_per_lambda_d", OpaqueDisk::default_pixels_per_lambda_d, [](double v) { return v >= 1; },
                                      "a mask sampling of at least 1 pixel per λ/D"));
    const int charge = static_cast<int>(fpm_s.integer("charge", 2, [](auto v) { return v != 0 && std::abs(v) <= VortexMask::max_charge; },
                                                      "a non-zero topological charge within ±64"));
    if (disk) model["fpm"] = {{"kind", fpm_kind}, {"radius_lambda_d", fpm.radius_lambda_d()}, {"pixels_per_lambda_d", fpm.pixels_per_lambda_d()}};
    else if (fpm_kind == "vortex") model["fpm"] = {{"kind", fpm_kind}, {"charge", charge}};
    else model["fpm"] = {{"kind", fpm_kind}};

    const Section apo_s(cfg, "apodizer", {"kind", "design_pupil", "iterations", "file"});
    // an APLC apodizer is designed for the opaque disk: behind a phase mask the default is none
    const std::string apo_kind = apo_s.choice("kind", disk ? "aplc" : "none", {"aplc", "none", "fits"});
    if (apo_kind == "aplc" && !disk)
        apo_s.fail("kind", "\"none\" or \"fits\" with a phase mask (an APLC apodizer is designed for [fpm] kind = \"opaque_disk\")",
                   "\"aplc\" with [fpm] kind = \"" + fpm_kind + "\"");
    model["apodizer"] = {{"kind", apo_kind}};
    Image apodizer;
    if (apo_kind == "none") {
        apodizer = Image::Ones(grid.size(), grid.size());
    } else if (apo_kind == "fits") {
        const std::filesystem::path f = apo_s.required_file("file", "(apodizer kind = \"fits\")");
        model["apodizer"]["file_digest"] = detail::file_digest(f);
        apodizer = transmission_map(read_fits_image(f, grid.size(), grid.size()), grid, f.string());
    } else {
        const std::string design = apo_s.choice("design_pupil", "vlt", {"vlt", "circular", "pupil"});
        const int iterations = static_cast<int>(apo_s.integer("iterations", 1, [](auto v) { return v >= 0 && v <= 100000; },
                                                              "a count of power iterations >= 0 (0: the converged prolate)"));
        model["apodizer"]["design_pupil"] = design;
        model["apodizer"]["iterations"] = iterations;
        const Image design_pupil = design == "vlt" ? vlt_pupil(grid) : design == "circular" ? circular_aperture(grid) : pupil;
        apodizer = aplc_apodizer(design_pupil, grid, fpm, {.iterations = iterations}).transmission;
    }

    const Section stop_s(cfg, "lyot_stop", {"outer_diameter", "obstruction_diameter", "spider_width", "dead_actuator_patches",
                                            "patch_diameter", "file"});
    Image stop;
    LyotStopGeometry stop_geometry;
    if (stop_s.has("file")) {
        const std::filesystem::path f = *stop_s.file("file");
        model["lyot_stop"] = {{"file_digest", detail::file_digest(f)}};
        stop = transmission_map(read_fits_image(f, grid.size(), grid.size()), grid, f.string());
    } else {
        stop_geometry.outer_diameter = stop_s.number("outer_diameter", 0.96, positive, "a positive fraction of D");
        stop_geometry.obstruction_diameter = stop_s.number("obstruction_diameter", 0.20, non_negative, "a non-negative fraction of D");
        stop_geometry.spider_width = stop_s.number("spider_width", 0.025, non_negative, "a non-negative fraction of D");
        const bool patches = stop_s.boolean("dead_actuator_patches", true);
        const double patch = stop_s.number("patch_diameter", 0.05, positive, "a positive fraction of D");
        if (patches)
            for (const auto& d : dm.dead) {
                const auto [x, y] = actuator_position(dm, d.index);
                stop_geometry.patches.push_back({x, y, patch});
            }
        model["lyot_stop"] = {{"outer_diameter", stop_geometry.outer_diameter}, {"obstruction_diameter", stop_geometry.obstruction_diameter},
                              {"spider_width", stop_geometry.spider_width}, {"dead_actuator_patches", patches}, {"patch_diameter", patch}};
        stop = lyot_stop(grid, stop_geometry);
    }

    const Section det_s(cfg, "detector", {"pixels", "mas_per_pixel"});
    const int pixels = static_cast<int>(det_s.integer("pixels", 128, [](auto v) { return v >= 8 && v <= 4096; },
                                                      "an integer detector size in [8, 4096] pixels"));
    const double mas_per_pixel = det_s.number("mas_per_pixel", sphere::mas_per_pixel, positive, "a positive pixel scale in mas");
    const AngularScale scale(wavelength_m, diameter_m);
    const FocalGrid detector(scale.pixels_per_lambda_d(mas_per_pixel), pixels);
    model["detector"] = {{"pixels", pixels}, {"mas_per_pixel", mas_per_pixel}};

    const Section dh_s(cfg, "dark_hole", {"shape", "side", "inner_edge_lambda_d", "depth_lambda_d", "width_lambda_d", "outer_lambda_d"});
    const std::string shape = dh_s.choice("shape", "half", {"half", "full", "annulus"});
    // below the star, as in the paper (its Fig. 3): the paper's two vertical pokes leave no ill-conditioned bar there
    const std::string side = dh_s.choice("side", "bottom", {"right", "left", "top", "bottom"});
    const double inner = dh_s.number("inner_edge_lambda_d", 2.85, non_negative, "a non-negative separation in λ/D");
    const double depth = dh_s.number("depth_lambda_d", 13.0, positive, "a positive size in λ/D");
    const double width = dh_s.number("width_lambda_d", 31.0, positive, "a positive size in λ/D");
    const double outer = dh_s.number("outer_lambda_d", 15.85, [inner](double v) { return v > inner; }, "an outer radius beyond the inner edge, in λ/D");
    const Side hdh_side = side == "right" ? Side::right : side == "left" ? Side::left : side == "top" ? Side::top : Side::bottom;
    const DarkHoleShape dark_hole_shape{shape, hdh_side, inner, depth, width, outer};
    const Region dark_hole = dark_hole_shape.draw(detector);
    if (dark_hole.empty()) dh_s.fail("shape", "a dark hole with at least one detector pixel", "an empty region");
    model["dark_hole"] = {{"shape", shape}, {"side", side}, {"inner_edge_lambda_d", inner}, {"depth_lambda_d", depth},
                          {"width_lambda_d", width}, {"outer_lambda_d", outer}};
    model["method"] = "darkhole 0.1 jacobian, flat DM";

    // The simulated instrument's truth: not part of the model.
    const Section ab_s(cfg, "aberrations", {"kind", "phase_rms_nm", "amplitude_rms", "power_law", "seed", "remove_tip_tilt", "phase_file",
                                            "log_amplitude_file"});
    const std::string ab_kind = ab_s.choice("kind", instrument.files() ? "none" : "generated", {"generated", "fits", "none"});
    Aberrations truth;
    json ab = {{"kind", ab_kind}};
    if (ab_kind == "generated") {
        truth = generated_aberrations(ab_s, grid, pupil, wavelength_m, ab);
    } else if (ab_kind == "fits") {
        if (const auto f = ab_s.file("phase_file")) {
            const Image nm = read_fits_image(*f, grid.size(), grid.size());
            detail::require_finite(nm, f->string());
            truth.phase = nm * (2 * pi * 1e-9 / wavelength_m);
            ab["phase_file_digest"] = detail::file_digest(*f);
        }
        if (const auto f = ab_s.file("log_amplitude_file")) {
            truth.log_amplitude = read_fits_image(*f, grid.size(), grid.size());
            detail::require_finite(truth.log_amplitude, f->string());
            ab["log_amplitude_file_digest"] = detail::file_digest(*f);
        }
        if (truth.phase.size() == 0 && truth.log_amplitude.size() == 0)
            ab_s.fail("phase_file", "a phase_file or a log_amplitude_file for kind = \"fits\"", "neither");
    }

    const Section pr_s(cfg, "probes", {"layout", "count", "height_nm", "ring_radius", "actuators", "adaptive", "adaptive_reference",
                                       "adaptive_min_scale", "dm"});
    const auto probe_dm = static_cast<std::size_t>(pr_s.integer("dm", 1, [&](auto v) { return v >= 1 && v <= static_cast<std::int64_t>(dms.size()); },
                                                                "the number of a DM of [[dm]] (from 1)") - 1);
    const std::string layout = pr_s.choice("layout", "below_obstruction", {"below_obstruction", "ring", "actuators"});
    const int count = static_cast<int>(pr_s.integer("count", 2, [](auto v) { return v >= 2 && v <= 64; }, "a probe count in [2, 64]"));
    const double height_nm = pr_s.number("height_nm", sphere::probe_height_m * 1e9, positive, "a positive probe height in nm");
    const double ring_radius = pr_s.number("ring_radius", 14.0, positive, "a positive ring radius in pitches");
    const DeformableMirror mirror(grid, dms[probe_dm]);
    const int probe_n = dms[probe_dm].actuators_across;
    std::vector<Vector> probes;
    json pr = {{"layout", layout}, {"height_nm", height_nm}};
    if (layout == "below_obstruction") {
        probes = probes_below_obstruction(mirror, stop_geometry.obstruction_diameter, height_nm * 1e-9, count);
        pr["count"] = count;
    } else if (layout == "ring") {
        probes = probes_on_ring(mirror, count, ring_radius, height_nm * 1e-9);
        pr.update({{"count", count}, {"ring_radius", ring_radius}});
    } else {
        const auto at = pr_s.pairs("actuators", {}, [probe_n](auto r, auto c) { return r >= 0 && r < probe_n && c >= 0 && c < probe_n; },
                                   "[row, column] pairs on the actuator grid");
        if (at.size() < 2) pr_s.fail("actuators", "at least 2 [row, column] pairs for layout = \"actuators\"", std::to_string(at.size()));
        std::vector<int> indices;
        for (auto [r, c] : at) indices.push_back(r * probe_n + c);
        probes = actuator_pokes(mirror, indices, height_nm * 1e-9);
        pr["actuators"] = at;
    }
    if (dms.size() > 1) {
        // the probes are commands of every DM: the probing DM's heights in its place, the others flat
        int offset = 0, total = 0;
        for (std::size_t i = 0; i < dms.size(); ++i) {
            if (i < probe_dm) offset += dms[i].actuators_across * dms[i].actuators_across;
            total += dms[i].actuators_across * dms[i].actuators_across;
        }
        for (Vector& p : probes) {
            Vector full = Vector::Zero(total);
            full.segment(offset, p.size()) = p;
            p = std::move(full);
        }
        pr["dm"] = probe_dm + 1;
    }

    ControlSettings control;
    AdaptiveProbes& adaptive = control.pairwise.adaptive;
    adaptive.enabled = pr_s.boolean("adaptive", false);
    adaptive.reference = pr_s.number("adaptive_reference", adaptive.reference, positive, "a positive normalised intensity");
    adaptive.min_scale = pr_s.number("adaptive_min_scale", adaptive.min_scale, [](double v) { return v > 0 && v <= 1; },
                                     "a fraction of the probe height in (0, 1]");
    pr.update({{"adaptive", adaptive.enabled}, {"adaptive_reference", adaptive.reference}, {"adaptive_min_scale", adaptive.min_scale}});
    const Section est_s(cfg, "estimator", {"kind", "mode", "max_condition", "follow_dm", "saturation", "bad_pixel_map", "outlier_factor"});
    control.estimator = est_s.choice("kind", "pairwise", {"pairwise", "perfect"});
    if (instrument.files() && control.estimator == "perfect")
        est_s.fail("kind", "\"pairwise\" with [instrument] kind = \"files\" (the perfect estimator reads a simulation's true field)", "\"perfect\"");
    control.subbands = subbands;
    control.estimator_mode = est_s.choice("mode", "per_subband", {"per_subband", "broadband"});
    if (control.estimator_mode == "broadband" && (bandwidth_nm == 0 || control.estimator == "perfect"))
        est_s.fail("mode", "\"per_subband\" unless [optics] bandwidth_nm is above 0 and kind = \"pairwise\"", "\"broadband\"");
    if (control.estimator_mode == "broadband" && adaptive.enabled)
        pr_s.fail("adaptive", "false with [estimator] mode = \"broadband\" (one image over the band: a camera per sub-band takes them)", "true");
    control.pairwise.max_condition = est_s.number("max_condition", 20.0, [](double v) { return v > 1; }, "a condition number above 1");
    control.pairwise.follow_dm = est_s.boolean("follow_dm", false);
    control.pairwise.saturation = est_s.number("saturation", std::numeric_limits<double>::infinity(), positive,
                                               "a positive saturation level in normalised intensity");
    control.pairwise.outlier_factor = est_s.number("outlier_factor", 0.0, non_negative, "a non-negative factor (0: off)");
    json est = {{"kind", control.estimator}, {"max_condition", control.pairwise.max_condition}, {"follow_dm", control.pairwise.follow_dm},
                {"outlier_factor", control.pairwise.outlier_factor}};
    if (std::isfinite(control.pairwise.saturation)) est["saturation"] = control.pairwise.saturation;
    if (const auto f = est_s.file("bad_pixel_map")) {
        const Image map = read_fits_image(*f, detector.rows(), detector.cols());
        detail::require_finite(map, f->string());
        control.pairwise.bad_pixels = map != 0.0;
        est["bad_pixel_map_digest"] = detail::file_digest(*f);
        est["bad_pixels"] = control.pairwise.bad_pixels.count();
    }

    const std::string reg = ctl_s.choice("regularization", "truncated_svd", {"truncated_svd", "tikhonov"});
    const int modes = static_cast<int>(ctl_s.integer("modes", sphere::modes_half_dark_hole, [](auto v) { return v >= 1; }, "a positive mode count"));
    const double alpha = ctl_s.number("tikhonov", 1e-2, positive, "a positive Tikhonov parameter relative to the largest singular value");
    const std::string schedule = ctl_s.choice("schedule", "fixed", {"fixed", "relax_and_bump"});
    if (reg == "truncated_svd") control.regularization = TruncatedSvd{modes};
    else control.regularization = Tikhonov{alpha};
    if (schedule == "relax_and_bump" && reg != "tikhonov")
        ctl_s.fail("schedule", "\"fixed\" unless regularization = \"tikhonov\"", "\"relax_and_bump\"");
    control.relax_and_bump = schedule == "relax_and_bump";
    control.method = ctl_s.choice("method", "efc", {"efc", "adjoint"});
    if (control.method == "adjoint" && reg != "tikhonov")
        ctl_s.fail("method", "\"efc\" unless regularization = \"tikhonov\" (the adjoint controller solves Tikhonov's cost)", "\"adjoint\"");
    control.adjoint.tolerance = ctl_s.number("adjoint_tolerance", control.adjoint.tolerance, [](double v) { return v > 0 && v < 1; },
                                             "a relative tolerance in (0, 1)");
    control.adjoint.max_iterations = static_cast<int>(ctl_s.integer("adjoint_iterations", control.adjoint.max_iterations,
                                                                    [](auto v) { return v >= 1 && v <= 1000000; }, "1 to 1000000 iterations per step"));
    control.efc.gain = ctl_s.number("gain", sphere::loop_gain, [](double v) { return v > 0 && v <= 2; }, "a loop gain in (0, 2]");
    control.efc.stroke_limit_m = ctl_s.number("stroke_limit_nm", 0.0, non_negative, "a non-negative stroke in nm (0: none)") * 1e-9;
    control.efc.step_limit_m = ctl_s.number("step_limit_nm", 0.0, non_negative, "a non-negative step in nm (0: none)") * 1e-9;
    if (dms.size() > 1) control.efc.dms = dm_control;
    const auto rings = ctl_s.number_rows("spatial_weights", 3, [](const std::vector<double>& r) { return r[0] >= 0 && r[1] > r[0] && r[2] > 0; },
                                         "[inner λ/D, outer λ/D, weight] rows with 0 <= inner < outer and a positive weight");
    json rings_json = json::array();
    for (const auto& r : rings) control.spatial_weights.push_back({r[0], r[1], r[2]}), rings_json.push_back(r);
    control.max_rise_factor = ctl_s.number("max_rise_factor", 0.0, [](double v) { return v == 0 || v > 1; }, "a factor above 1 (0: off)");
    control.iterations = static_cast<int>(ctl_s.integer("iterations", 10, [](auto v) { return v >= 0 && v <= 100000; }, "a non-negative iteration count"));
    control.relinearize_every = static_cast<int>(ctl_s.integer("relinearize_every", 0, [](auto v) { return v >= 0; }, "a non-negative period (0: never)"));
    control.model_steps = static_cast<int>(ctl_s.integer("model_steps", 1, [](auto v) { return v >= 1 && v <= 20; },
                                                         "1 to 20 steps through the model per correction (1: the linear EFC step)"));
    if (control.method == "adjoint" && control.model_steps != 1)
        ctl_s.fail("model_steps", "1 with method = \"adjoint\" (it re-linearises at every command; model_iterations follows the model's non-linear response)",
                   std::to_string(control.model_steps));
    control.model_iterations = static_cast<int>(ctl_s.integer("model_iterations", 1, [](auto v) { return v >= 1 && v <= 20; },
                                                              "1 to 20 corrections on the model per image (1: one per image)"));
    control.max_rising = static_cast<int>(ctl_s.integer("max_rising", 2, [](auto v) { return v >= 0; }, "a non-negative count (0: off)"));
    control.jacobian_model = ctl_s.choice("jacobian_model", "ideal", {"ideal", "truth"});
    if (control.jacobian_model == "truth" && instrument.files())
        ctl_s.fail("jacobian_model", "\"ideal\" with [instrument] kind = \"files\" (a bench keeps its truth to itself)", "\"truth\"");

    const Section noise_s(cfg, "noise", {"photons_per_second", "exposure_s", "read_noise_e", "background_e_per_s", "seed"});
    json noise_json;
    const NoiseOptions noise = noise_options(noise_s, "seed", noise_json);

    // the far side of a bench session's folders, for darkhole simulate-bench
    SimulatedBenchSettings simulated;
    json simulated_json;
    if (instrument.files()) {
        const Section sb_s(cfg, "simulated_bench", {"offset_x_px", "offset_y_px", "rotation_deg", "images", "phase_rms_nm", "amplitude_rms",
                                                    "power_law", "seed", "remove_tip_tilt", "photons_per_second", "exposure_s", "read_noise_e",
                                                    "background_e_per_s", "noise_seed", "counts", "flat_rms", "dark_counts_per_s",
                                                    "bad_pixels", "defects_seed", "nd_transmission", "psf_exposure_s",
                                                    "psf_through_aberrations", "drift_nm", "drift_wavefront_nm", "drift_log_amplitude",
                                                    "drift_power_law", "drift_seed"});
        simulated.truth = generated_aberrations(sb_s, grid, pupil, wavelength_m, simulated_json);
        simulated.noise = noise_options(sb_s, "noise_seed", simulated_json);
        simulated.drift = drift_options(sb_s, 0.0, simulated_json);
        const auto offset = [](double v) { return std::abs(v) <= 20; };
        simulated.offset_x_px = sb_s.number("offset_x_px", 0.0, offset, "an offset within ±20 pixels");
        simulated.offset_y_px = sb_s.number("offset_y_px", 0.0, offset, "an offset within ±20 pixels");
        simulated.rotation_deg = sb_s.number("rotation_deg", 0.0, [](double v) { return std::abs(v) <= 10; }, "a rotation within ±10 degrees");
        simulated.images = sb_s.integer("images", 0, [](auto v) { return v >= 0; }, "a non-negative count (0: until told to stop)");
        simulated_json.update({{"offset_x_px", simulated.offset_x_px}, {"offset_y_px", simulated.offset_y_px},
                               {"rotation_deg", simulated.rotation_deg}, {"images", simulated.images}});
        simulated.counts = sb_s.boolean("counts", false);
        if (simulated.counts && simulated.noise.peak_photons_per_second == 0)
            sb_s.fail("counts", "photons_per_second above 0 with counts = true (the off-axis peak rate the counts scale with)", "true");
        simulated.flat_rms = sb_s.number("flat_rms", simulated.flat_rms, [](double v) { return v >= 0 && v < 0.3; }, "a flat's rms in [0, 0.3)");
        simulated.dark_counts_per_s = sb_s.number("dark_counts_per_s", simulated.dark_counts_per_s, non_negative, "a non-negative rate in counts per second");
        simulated.bad_pixels = sb_s.integer("bad_pixels", simulated.bad_pixels, [&](auto v) { return v >= 0 && v < pixels * pixels / 10; },
                                            "a count of bad pixels below a tenth of the detector");
        simulated.defects_seed = static_cast<std::uint64_t>(sb_s.integer("defects_seed", 5, [](auto v) { return v >= 0; }, "a non-negative seed"));
        simulated.nd_transmission = sb_s.number("nd_transmission", simulated.nd_transmission, [](double v) { return v > 0 && v <= 1; },
                                                "a neutral-density transmission in (0, 1]");
        simulated.psf_exposure_s = sb_s.number("psf_exposure_s", simulated.psf_exposure_s, positive, "a positive exposure in s");
        simulated.psf_through_aberrations = sb_s.boolean("psf_through_aberrations", true);
        if (simulated.counts)
            simulated_json.update({{"counts", true}, {"flat_rms", simulated.flat_rms}, {"dark_counts_per_s", simulated.dark_counts_per_s},
                                   {"bad_pixels", simulated.bad_pixels}, {"defects_seed", simulated.defects_seed},
                                   {"nd_transmission", simulated.nd_transmission}, {"psf_exposure_s", simulated.psf_exposure_s},
                                   {"psf_through_aberrations", simulated.psf_through_aberrations}});
        // over a band the bench answers with a cube of sub-band images, normalised
        if (bandwidth_nm > 0 && simulated.counts && control.estimator_mode == "broadband")
            sb_s.fail("counts", "false with [estimator] mode = \"broadband\" (over a band the frames are each sub-band camera's)", "true");
    }
    std::optional<LinearCommandMap> command_map;
    if (const toml::node* node = cfg.table().get("command_map")) {
        if (!instrument.files())
            detail::fail<ConfigError>(cfg.where(*node, "command_map"), "[command_map] only with [instrument] kind = \"files\"", "kind = \"simulated\"");
        const Section map_s(cfg, "command_map", {"file", "offset_file"});
        Eigen::Index heights = 0;
        for (const DmGeometry& g : dms) heights += static_cast<Eigen::Index>(g.actuators_across) * g.actuators_across;
        const std::filesystem::path f = map_s.required_file("file", "(the matrix from heights to the bench's commands, outputs x heights)");
        LinearCommandMap map = read_command_map(f, heights);
        json m = {{"file", f.string()}, {"file_digest", detail::file_digest(f)}, {"outputs", map.outputs()}, {"heights", heights}};
        if (const auto o = map_s.file("offset_file")) {
            const Image offset = read_fits_image(*o, 1, map.outputs());
            map = LinearCommandMap(map.matrix(), offset.row(0).transpose().matrix());
            m.update({{"offset_file", o->string()}, {"offset_file_digest", detail::file_digest(*o)}});
        }
        command_map = std::move(map);
        all["command_map"] = m;
    }

    std::optional<CalibrationFrames> frames;
    if (const toml::node* node = cfg.table().get("calibration_frames")) {
        if (!instrument.files())
            detail::fail<ConfigError>(cfg.where(*node, "calibration_frames"), "[calibration_frames] only with [instrument] kind = \"files\" "
                                      "(a simulation's images are normalised already)", "kind = \"simulated\"");
        if (bandwidth_nm > 0 && control.estimator_mode == "broadband")
            detail::fail<ConfigError>(cfg.where(*node, "calibration_frames"), "[calibration_frames] over a band with a camera per sub-band "
                                      "([estimator] mode = \"per_subband\": each camera's frames, its sub-band's PSF)", "mode = \"broadband\"");
        // over a band a frame file is a cube with a plane per sub-band camera, or one frame every camera shares
        const std::size_t cameras = bandwidth_nm > 0 ? static_cast<std::size_t>(control.subbands) : 1;
        std::vector<std::vector<Image>> planes;  // per frame key, per camera
        const Section fr_s(cfg, "calibration_frames", {"background_file", "flat_file", "bad_pixel_file", "psf_file", "psf_exposure_s",
                                                       "nd_transmission", "exposure_s"});
        CalibrationFrames f;
        json fj;
        const auto frame = [&](const std::string& key, bool required) {
            const auto path = required ? std::optional(fr_s.required_file(key, "(a frame on the [detector] grid)")) : fr_s.file(key);
            planes.emplace_back(cameras);
            if (!path) return Image();
            FitsData data = read_fits(*path);
            const std::string size = std::to_string(detector.rows()) + " x " + std::to_string(detector.cols());
            // a PSF is each sub-band's own; the detector's frames may be one every camera shares
            bool fits = (data.planes.size() == 1 && (cameras == 1 || key != "psf_file")) || (cameras > 1 && data.planes.size() == cameras);
            for (const Image& p : data.planes) fits = fits && p.rows() == detector.rows() && p.cols() == detector.cols();
            if (!fits)
                detail::fail<FileError>(path->string(), cameras == 1 ? "one " + size + " frame on the [detector] grid"
                                        : key == "psf_file" ? "a cube of " + std::to_string(cameras) + " " + size + " frames, each sub-band camera's off-axis PSF in the band's order"
                                                            : "one " + size + " frame every sub-band camera shares, or a cube of " + std::to_string(cameras) +
                                                                  " (one per camera, in the band's order)");
            for (std::size_t b = 0; b < cameras; ++b) planes.back()[b] = data.planes[data.planes.size() == 1 ? 0 : b];
            fj[key] = path->string();
            fj[key + "_digest"] = detail::file_digest(*path);
            if (key == "psf_file") {  // its exposure and neutral density, when the file says them
                if (data.keywords.count("EXPTIME")) f.psf_exposure_s = data.number("EXPTIME");
                if (data.keywords.count("NDTRANS")) f.nd_transmission = data.number("NDTRANS");
            }
            return std::move(data.planes[0]);
        };
        f.background_rate = frame("background_file", true);
        f.flat = frame("flat_file", false);
        f.bad_pixels = frame("bad_pixel_file", false);
        f.psf = frame("psf_file", true);
        f.psf_exposure_s = fr_s.number("psf_exposure_s", f.psf_exposure_s, positive, "a positive exposure of the PSF frame in s (or EXPTIME in its file)");
        f.nd_transmission = fr_s.number("nd_transmission", f.nd_transmission, [](double v) { return v > 0 && v <= 1; },
                                        "the PSF frame's neutral-density transmission in (0, 1] (or NDTRANS in its file)");
        f.exposure_s = fr_s.number("exposure_s", 0.0, positive, "the positive exposure in s of every image the bench sends");
        if (f.psf_exposure_s <= 0) fr_s.fail("psf_exposure_s", "the PSF frame's exposure in s (here, or EXPTIME in its file)", "neither");
        if (f.nd_transmission <= 0) fr_s.fail("nd_transmission", "the PSF frame's neutral-density transmission (here, or NDTRANS in its file)", "neither");
        if (f.exposure_s <= 0) fr_s.fail("exposure_s", "the exposure in s of every image the bench sends", "nothing");
        if (cameras > 1)
            for (std::size_t b = 0; b < cameras; ++b) {
                CalibrationFrames c = f;
                c.background_rate = planes[0][b], c.flat = planes[1][b], c.bad_pixels = planes[2][b], c.psf = planes[3][b];
                f.cameras.push_back(std::move(c));
            }
        // every frame is checked now, before anything is written (the peak fraction comes with the model)
        (void)f.calibration(1.0);
        for (const CalibrationFrames& c : f.cameras) (void)c.calibration(1.0);
        fj.update({{"psf_exposure_s", f.psf_exposure_s}, {"nd_transmission", f.nd_transmission}, {"exposure_s", f.exposure_s}});
        all["calibration_frames"] = fj;
        frames = std::move(f);
    }

    const Section cen_s(cfg, "centring", {"before_loop", "placement_file", "patterns"});
    CentringSettings centring;
    centring.before_loop = cen_s.boolean("before_loop", false);
    centring.placement_file = cen_s.file("placement_file");
    if (centring.before_loop && centring.placement_file)
        cen_s.fail("placement_file", "either a placement file or before_loop = true, not both", "both");
    {
        const DmGeometry& probing = dms[probe_dm];
        const double nyquist = 0.5 * probing.actuators_across;
        // each spot, with the centroid's reach of 1.5 λ/D, must lie on the detector
        const double reach = 0.5 * std::min(detector.rows(), detector.cols()) / detector.pixels_per_lambda_d() - 1.5;
        const auto rows = cen_s.number_rows("patterns", 3, [&](const std::vector<double>& r) {
            return r[0] > 0 && r[0] < nyquist && r[0] < reach && r[1] > 0 && r[1] <= 100 && std::abs(r[2]) <= 360; },
            "[cycles per pupil, amplitude nm, angle degrees] rows: 0 < cycles < " + std::to_string(std::min(nyquist, reach)) +
            " (the DM's Nyquist frequency and the detector's edge less 1.5 λ/D), 0 < amplitude <= 100 nm, |angle| <= 360°");
        for (const auto& r : rows) centring.patterns.push_back({.cycles = r[0], .angle_rad = r[2] * pi / 180, .amplitude_m = r[1] * 1e-9});
        if (centring.patterns.empty()) {
            const double cycles = std::min(10.0, std::floor(std::min(nyquist, reach) - 1));
            if (cycles < 2 && (centring.before_loop || centring.placement_file))
                cen_s.fail("patterns", "a detector and a DM wide enough for satellite spots at 2 λ/D or more", "none fits");
            for (double angle : {0.0, 90.0}) centring.patterns.push_back({.cycles = cycles, .angle_rad = angle * pi / 180, .amplitude_m = 10e-9});
        }
        if (centring.patterns.size() < 2) cen_s.fail("patterns", "at least 2 patterns (their scatter is the measurement's uncertainty)", "1");
    }
    if (centring.registers()) {
        // over a band each sub-band camera's spots give its sampling, and each sub-band's model is registered
        if (bandwidth_nm > 0 && control.estimator_mode == "broadband")
            cen_s.fail(centring.before_loop ? "before_loop" : "placement_file",
                       "no centring with [estimator] mode = \"broadband\" (one image of the whole band: each wavelength's spots land elsewhere)",
                       "\"broadband\"");
        if (control.estimator == "perfect")
            cen_s.fail(centring.before_loop ? "before_loop" : "placement_file",
                       "no centring with [estimator] kind = \"perfect\" (it reads the simulation's field on the model's own grid)", "\"perfect\"");
    }
    json cen = {{"before_loop", centring.before_loop}, {"patterns", json::array()}};
    for (const auto& p : centring.patterns) cen["patterns"].push_back({p.cycles, p.amplitude_m * 1e9, p.angle_rad * 180 / pi});
    if (centring.placement_file) cen.update({{"placement_file", centring.placement_file->string()}, {"placement_file_digest", detail::file_digest(*centring.placement_file)}});
    all["centring"] = cen;

    const Section cal_s(cfg, "calibration", {"enabled", "after", "every", "basis", "refinement", "phase_prior_nm", "log_amplitude_prior",
                                             "fit_amplitude", "iterations", "exposures", "sub_band_model", "search_pupil_pixels",
                                             "refine_iterations", "search_precision", "tolerance", "relinearize_controller", "patch_propagation"});
    CalibrationSettings& cal = control.calibration;
    cal.enabled = cal_s.boolean("enabled", false);
    if (cal.enabled && bandwidth_nm > 0 && control.estimator_mode == "broadband")
        cal_s.fail("enabled", "false with [estimator] mode = \"broadband\" (over a band the calibration fits each sub-band camera's images)", "true");
    cal.after = static_cast<int>(cal_s.integer("after", 1, [](auto v) { return v >= 1 && v <= 100000; }, "an iteration in [1, 100000]"));
    cal.every = static_cast<int>(cal_s.integer("every", 3, [](auto v) { return v >= 0 && v <= 100000; }, "a period in [0, 100000] (0: once)"));
    cal.basis = cal_s.choice("basis", "fine", {"fine", "dm", "pixels"});
    cal.refinement = static_cast<int>(cal_s.integer("refinement", 2, [](auto v) { return v >= 1 && v <= 8; }, "1 to 8 functions per actuator pitch"));
    CalibrationOptions& co = cal.options;
    const double phase_prior_nm = cal_s.number("phase_prior_nm", co.phase_rms_rad * wavelength_m / (2 * pi) * 1e9,
                                               [](double v) { return v >= 1e-3 && v <= 1e6; }, "a prior rms in [0.001, 1e6] nm");
    // the default stays the library's own, not its round trip through nm
    if (cal_s.has("phase_prior_nm")) co.phase_rms_rad = phase_prior_nm * 1e-9 * 2 * pi / wavelength_m;
    co.log_amplitude_rms = cal_s.number("log_amplitude_prior", co.log_amplitude_rms, [](double v) { return v >= 1e-6 && v <= 100; },
                                        "a prior rms of the log-amplitude in [1e-6, 100]");
    co.fit_log_amplitude = cal_s.boolean("fit_amplitude", true);
    co.max_iterations = static_cast<int>(cal_s.integer("iterations", co.max_iterations, [](auto v) { return v >= 1 && v <= 100000; },
                                                       "1 to 100000 optimiser iterations"));
    // a coarse search only where the model is finer than it: a run at 64 pupil pixels keeps its own sampling
    const auto search_pixels = cal_s.integer("search_pupil_pixels", 0, [&](auto v) {
        return v == 0 || (v >= 32 && (v >= pupil_pixels || (pupil_pixels % v == 0 && grid_pixels % (pupil_pixels / v) == 0)));
    }, "0 (none) or 32 pupil pixels or more that divide [optics] pupil_pixels (" + std::to_string(pupil_pixels) +
           ") by a factor that also divides the pupil array's side (" + std::to_string(grid_pixels) + ")");
    cal.coarse_binning = search_pixels > 0 && search_pixels < pupil_pixels ? static_cast<int>(pupil_pixels / search_pixels) : 1;
    cal.coarse_single_precision = cal_s.choice("search_precision", std::string("single"), {"single", "double"}) == "single";
    co.refine_iterations = static_cast<int>(cal_s.integer("refine_iterations", co.refine_iterations, [](auto v) { return v >= 0 && v <= 100000; },
                                                          "0 to 100000 optimiser iterations"));
    co.tolerance = cal_s.number("tolerance", co.tolerance, [](double v) { return v >= 1e-15 && v < 1; }, "a relative decrease in [1e-15, 1)");
    cal.relinearize_controller = cal_s.boolean("relinearize_controller", true);
    co.patch_propagation = *enum_named<CalibrationOptions::Patches>(
        patch_propagation_names, cal_s.choice("patch_propagation", std::string(name_of(patch_propagation_names, co.patch_propagation)), patch_propagation_names));
    cal.exposures = static_cast<std::size_t>(cal_s.integer("exposures", 64, [](auto v) { return v >= 1 && v <= 10000; },
                                                           "1 to 10000 images kept"));
    if (cal.basis == "pixels") co.prior = CalibrationOptions::Prior::power_law;
    cal.sub_band_fit = *enum_named<SubBandFit>(sub_band_fit_names, cal_s.choice("sub_band_model", std::string(name_of(sub_band_fit_names, cal.sub_band_fit)),
                                                                                sub_band_fit_names));
    if (cal.sub_band_fit == SubBandFit::wavelengths && !(cal.enabled && bandwidth_nm > 0))
        cal_s.fail("sub_band_model", "\"centre\" unless enabled = true over a band ([optics] bandwidth_nm above 0)", "\"wavelengths\"");
    if (cal.sub_band_fit == SubBandFit::wavelengths && centring.registers())
        cal_s.fail("sub_band_model", "\"centre\" with [centring] (each sub-band camera is registered at its sub-band's centre)", "\"wavelengths\"");
    // the images' own noise sets the fit's weights; saturated and bad pixels stay out of it as out of the estimate
    if (noise.peak_photons_per_second > 0) {
        co.peak_photons = noise.peak_photons_per_second * noise.exposure_s;
        co.read_noise_e = noise.read_noise_e;
    }
    co.saturation = control.pairwise.saturation;
    co.bad_pixels = control.pairwise.bad_pixels;

    const Section mt_s(cfg, "maintenance", {"enabled", "images", "exposure_s", "photons_per_second", "read_noise_e", "seed", "drift_nm",
                                            "drift_seed", "drift_wavefront_nm", "drift_log_amplitude", "drift_power_law", "gain", "tikhonov", "dither_uncertainty", "dither_nm", "model_error",
                                            "start_relative_variance", "reprobe_every", "references", "average_from", "flux_scan"});
    MaintenanceSettings mt;
    mt.enabled = mt_s.boolean("enabled", false);
    const auto flux_ok = [](double v) { return v >= 1 && v <= 1e15; };
    constexpr std::string_view flux_expected = "a flux of 1 to 1e15 photons per second in the PSF peak";
    mt.images = mt_s.integer("images", mt.images, [](auto v) { return v >= 1 && v <= 1000000; }, "1 to 1000000 images");
    mt.exposure_s = mt_s.number("exposure_s", mt.exposure_s, [](double v) { return v > 0 && v <= 1e5; }, "an exposure in (0, 1e5] s");
    mt.photons_per_second = mt_s.number("photons_per_second", mt.photons_per_second, flux_ok, flux_expected);
    mt.read_noise_e = mt_s.number("read_noise_e", 0.0, [](double v) { return v >= 0 && v <= 1e6; }, "a read noise of 0 to 1e6 electrons");
    mt.seed = static_cast<std::uint64_t>(mt_s.integer("seed", 3, [](auto v) { return v >= 0; }, "a non-negative seed"));
    json drift_json;
    mt.drift = drift_options(mt_s, 0.3, drift_json);
    mt.gain = mt_s.number("gain", mt.gain, [](double v) { return v > 0 && v <= 1; }, "a loop gain in (0, 1]");
    mt.tikhonov = mt_s.number("tikhonov", mt.tikhonov, positive, "a positive Tikhonov parameter relative to the largest singular value");
    mt.ekf.dither_uncertainty = mt_s.number("dither_uncertainty", mt.ekf.dither_uncertainty, [](double v) { return v >= 0 && v <= 1e4; },
                                            "a factor from 0 to 1e4 (the dither's intensity over the filter's variance)");
    mt.ekf.dither_m = mt_s.number("dither_nm", 0.0, [](double v) { return v >= 0 && v < 1000; }, "a dither of 0 to 1000 nm rms") * 1e-9;
    if (mt.ekf.dither_m == 0 && mt.ekf.dither_uncertainty == 0)
        mt_s.fail("dither_uncertainty", "a positive factor, or a positive dither_nm (without a dither the filter cannot see the field's phase)", "0");
    mt.ekf.model_error = mt_s.number("model_error", mt.ekf.model_error, [](double v) { return v >= 0 && v <= 10; }, "a relative error from 0 to 10");
    mt.start_relative_variance = mt_s.number("start_relative_variance", mt.start_relative_variance, [](double v) { return v > 0 && v <= 100; },
                                             "a relative variance in (0, 100]");
    mt.reprobe_every = static_cast<int>(mt_s.integer("reprobe_every", 10, [](auto v) { return v >= 1 && v <= 100000; }, "a period of 1 to 100000 steps"));
    mt.references = mt_s.boolean("references", true);
    mt.average_from = mt_s.integer("average_from", std::min<long>(100, mt.images / 5), [&mt](auto v) { return v >= 0 && v < mt.images; },
                                   "an image count below images");
    mt.flux_scan = mt_s.numbers("flux_scan", flux_ok, flux_expected);
    if (mt.enabled) {
        if (instrument.files()) mt_s.fail("enabled", "false with [instrument] kind = \"files\" (maintenance drifts a simulated bench)", "true");
        if (bandwidth_nm > 0 && control.estimator_mode == "broadband")
            mt_s.fail("enabled", "false with [estimator] mode = \"broadband\" (over a band the filters need a camera per sub-band)", "true");
        if (control.method != "efc") mt_s.fail("enabled", "false unless [control] method = \"efc\" (the filter needs the Jacobian)", "true");
        if (control.estimator != "pairwise")
            mt_s.fail("enabled", "false unless [estimator] kind = \"pairwise\" (the filter starts from the loop's pair-wise estimate)", "true");
        if (centring.registers()) mt_s.fail("enabled", "false with a centring (maintenance runs on the model's own detector)", "true");
    }
    if (mt.enabled) {
        all["maintenance"] = {{"images", mt.images}, {"exposure_s", mt.exposure_s}, {"photons_per_second", mt.photons_per_second},
                              {"read_noise_e", mt.read_noise_e}, {"seed", mt.seed}, {"gain", mt.gain}, {"tikhonov", mt.tikhonov},
                              {"dither_uncertainty", mt.ekf.dither_uncertainty}, {"dither_nm", mt.ekf.dither_m * 1e9}, {"model_error", mt.ekf.model_error},
                              {"start_relative_variance", mt.start_relative_variance}, {"reprobe_every", mt.reprobe_every},
                              {"references", mt.references}, {"average_from", mt.average_from}, {"flux_scan", mt.flux_scan}};
        all["maintenance"].update(drift_json);
    }

    // a controller that knows the truth has another Jacobian (and cache key)
    if (control.jacobian_model == "truth") model["jacobian_model"] = {{"kind", "truth"}, {"aberrations", ab}};
    all["model"] = model;
    all["aberrations"] = ab;
    all["probes"] = pr;
    est["mode"] = control.estimator_mode;
    all["estimator"] = est;
    all["band"] = {{"center_nm", wavelength_m * 1e9}, {"bandwidth_nm", bandwidth_nm}, {"fractional_width", fractional_bandwidth},
                   {"wavelengths", wavelengths}, {"subbands", subbands}, {"spectrum", "flat (equal photons per unit wavelength)"}};
    all["control"] = {{"subbands", subbands}, {"regularization", reg}, {"modes", modes}, {"tikhonov", alpha}, {"tikhonov_scale", "relative to the largest singular value"},
                      {"schedule", schedule}, {"gain", control.efc.gain}, {"iterations", control.iterations},
                      {"relinearize_every", control.relinearize_every}, {"model_steps", control.model_steps}, {"model_iterations", control.model_iterations}, {"max_rising", control.max_rising},
                      {"max_rise_factor", control.max_rise_factor}, {"stroke_limit_nm", control.efc.stroke_limit_m * 1e9},
                      {"step_limit_nm", control.efc.step_limit_m * 1e9},
                      {"spatial_weights", rings_json}, {"jacobian_model", control.jacobian_model}, {"method", control.method},
                      {"adjoint_tolerance", control.adjoint.tolerance}, {"adjoint_iterations", control.adjoint.max_iterations}};
    all["calibration"] = {{"enabled", cal.enabled}, {"after", cal.after}, {"every", cal.every}, {"basis", cal.basis},
                          {"refinement", cal.refinement}, {"phase_prior_nm", phase_prior_nm}, {"log_amplitude_prior", co.log_amplitude_rms},
                          {"fit_amplitude", co.fit_log_amplitude}, {"iterations", co.max_iterations}, {"exposures", cal.exposures},
                          {"weights_peak_photons", co.peak_photons}, {"weights_read_noise_e", co.read_noise_e},
                          {"sub_band_model", name_of(sub_band_fit_names, cal.sub_band_fit)}, {"search_pupil_pixels", search_pixels}, {"coarse_binning", cal.coarse_binning},
                          {"search_precision", cal.coarse_single_precision ? "single" : "double"}, {"refine_iterations", co.refine_iterations}, {"tolerance", co.tolerance}, {"relinearize_controller", cal.relinearize_controller},
                          {"patch_propagation", name_of(patch_propagation_names, co.patch_propagation)}};
    if (instrument.files()) all["simulated_bench"] = simulated_json;
    else all["noise"] = noise_json;
    all["configuration_file"] = cfg.path().string();
    const std::string hash = detail::hex(detail::fnv1a(cfg.text()));
    all["configuration_hash"] = hash;

    ExperimentSpec x{.pupil_grid = grid, .detector = detector, .wavelength_m = wavelength_m, .fractional_bandwidth = fractional_bandwidth,
                     .wavelengths = wavelengths, .diameter_m = diameter_m, .pupil = pupil, .apodizer = apodizer, .lyot_stop = stop, .fpm = fpm,
                     .dm = dm, .truth_aberrations = std::move(truth), .dark_hole = dark_hole, .probes = std::move(probes), .control = control,
                     .noise = noise, .model_description = std::move(model), .description = std::move(all), .config_hash = hash};
    x.fpm_kind = fpm_kind;
    x.vortex_charge = charge;
    x.instrument = instrument;
    x.simulated_bench = std::move(simulated);
    x.command_map = std::move(command_map);
    x.centring = std::move(centring);
    x.frames = std::move(frames);
    x.dark_hole_shape = dark_hole_shape;
    x.sampling_check = sampling_check;
    x.maintenance = std::move(mt);
    x.config_text = cfg.text();
    x.config_file = cfg.path();
    x.dms = std::move(dms);
    x.dm_distances_m = std::move(distances);
    x.beam_diameter_m = beam_diameter_m;
    x.probe_dm = probe_dm;
    return x;
}

/// The sections a configuration may have, in the order the page of keys shows them.
inline constexpr std::array<std::string_view, 20> config_sections = {
    "optics", "pupil", "apodizer", "fpm", "lyot_stop", "detector", "dm", "aberrations", "dark_hole", "probes", "estimator",
    "control", "calibration", "noise", "instrument", "simulated_bench", "command_map", "centring", "calibration_frames", "maintenance"};

/// Every configuration key, section by section, as Markdown (docs/configuration.md): its type, default and accepted
/// values as the reader takes them, and its meaning (`detail::config_key_meanings`). The reader runs on the defaults
/// and on a few variants that reach the keys the defaults leave unread (a bench behind files, a phase mask, a band,
/// the calibration, ...); a key no variant reads shows its meaning only. Throws `ConfigError` if a key the reader
/// accepts has no meaning, or a meaning names no key: the page cannot fall behind the reader.
inline std::string describe_configuration() {
    ConfigRecord record;
    const std::vector<std::vector<std::string>> variants = {
        {},
        {"instrument.kind=\"files\"", "instrument.outbox=\"outbox\"", "instrument.inbox=\"inbox\"", "simulated_bench.counts=true",
         "simulated_bench.photons_per_second=1e9"},
        {"instrument.kind=\"files\"", "instrument.outbox=\"outbox\"", "instrument.inbox=\"inbox\"", "command_map.file=\"map.fits\""},
        {"instrument.kind=\"files\"", "instrument.outbox=\"outbox\"", "instrument.inbox=\"inbox\"", "calibration_frames.exposure_s=1"},
        {"fpm.kind=\"vortex\""},
        {"optics.bandwidth_nm=100", "control.subbands=3", "calibration.enabled=true", "probes.adaptive=true", "probes.layout=\"ring\""},
        {"control.regularization=\"tikhonov\"", "control.method=\"adjoint\"", "maintenance.enabled=true", "centring.before_loop=true",
         "dark_hole.shape=\"annulus\"", "probes.layout=\"actuators\"", "probes.actuators=[[20, 20]]"},
    };
    for (const auto& overrides : variants) {
        const ConfigFile cfg = ConfigFile::from_text("", "defaults.toml", overrides);
        cfg.record_into(&record);
        try {
            (void)spec_from_toml(cfg);
        } catch (const Error&) {
            // a variant that stops early (a file it cannot have) has still noted what it read
        }
    }
    std::map<std::string, std::string_view> meanings;
    for (const auto& [key, meaning] : detail::config_key_meanings()) meanings.emplace(std::string(key), meaning);
    std::map<std::string, std::vector<std::string>> keys;
    for (const auto& [section, list] : record.sections) keys[section] = list;
    for (const auto& [key, _] : meanings) {
        const auto dot = key.find('.');
        const auto it = keys.find(key.substr(0, dot));
        if (it == keys.end() || std::find(it->second.begin(), it->second.end(), key.substr(dot + 1)) == it->second.end())
            detail::fail<ConfigError>("config_key_meanings " + key, "a key the reader accepts", "a key it does not know");
    }
    const auto cell = [](std::string text) {
        for (std::size_t i = text.find('|'); i != std::string::npos; i = text.find('|', i + 2)) text.replace(i, 1, "\\|");
        return text;
    };
    std::ostringstream out;
    out << "# Configuration keys\n\n"
        << "<!-- Generated by `darkhole config --describe` from the reader's own checks; the test config_keys_page fails when this\n"
        << "     page is out of date: `build/examples/darkhole config --describe > docs/configuration.md`. -->\n\n"
        << "Every key of a `darkhole` configuration file, section by section. Every key is optional and takes the default\n"
        << "shown (the SPHERE reference bench of Potier et al. 2020); an unknown key or section, a wrong type or a value\n"
        << "outside what is accepted stops the program before it writes anything, with a message naming the file, the\n"
        << "line, the key and what was expected. `--set section.key=value` sets a key from the command line (the value in\n"
        << "TOML syntax); `--set dm[2].distance_m=0.6` reaches the second `[[dm]]` table. Relative file names are relative\n"
        << "to the configuration's folder. A key shown with — is read only where the defaults do not reach (a file, the frames\n"
        << "of a bench in counts); its meaning says when.\n";
    for (std::string_view name : config_sections) {
        const std::string section(name);
        const auto it = keys.find(section);
        if (it == keys.end()) detail::fail<ConfigError>("describe_configuration [" + section + "]", "a section some variant reads", "none");
        out << "\n## [" << section << "]" << (section == "dm" ? " or [[dm]], one table per DM" : "") << "\n\n"
            << "| key | type | default | accepted | meaning |\n|---|---|---|---|---|\n";
        for (const std::string& key : it->second) {
            const std::string full = section + "." + key;
            const auto meaning = meanings.find(full);
            if (meaning == meanings.end()) detail::fail<ConfigError>("config_key_meanings " + full, "a meaning for every key the reader accepts", "none");
            const auto reading = record.readings.find(full);
            const bool read = reading != record.readings.end();
            out << "| `" << key << "` | " << (read ? reading->second.type : "—") << " | " << (read ? cell(reading->second.fallback) : "—")
                << " | " << (read ? cell(reading->second.accepted) : "—") << " | " << cell(std::string(meaning->second)) << " |\n";
        }
    }
    return out.str();
}

}  // namespace darkhole
