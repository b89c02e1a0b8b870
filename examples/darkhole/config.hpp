#pragma once
// The `darkhole` program's configuration: a TOML file (toml++) read against a fixed schema. Every key has a
// default taken from the SPHERE reference bench; an unknown key or section, a wrong type or an out-of-range
// value is an error naming the file, the line, the key and what was expected.

#include <toml++/toml.h>

#include <algorithm>
#include <cstdint>
#include <filesystem>
#include <fstream>
#include <initializer_list>
#include <optional>
#include <set>
#include <sstream>
#include <string>
#include <vector>

#include "darkhole/core/error.hpp"

namespace darkhole::program {

namespace fs = std::filesystem;

/// A configuration error: names the file, the key and what was expected.
class ConfigError : public Error {
public:
    using Error::Error;
};

/// A parsed configuration file with `--set key=value` overrides applied.
class ConfigFile {
public:
    /// Parses `path`, then applies each "section.key=value" of `overrides` (the value in TOML syntax).
    ConfigFile(fs::path path, const std::vector<std::string>& overrides) : path_(std::move(path)) {
        std::error_code ec;
        if (!fs::is_regular_file(path_, ec)) detail::fail<ConfigError>(path_.string(), "a readable TOML configuration file");
        try {
            table_ = toml::parse_file(path_.string());
        } catch (const toml::parse_error& e) {
            std::ostringstream where;
            where << path_.string() << ':' << e.source().begin.line;
            detail::fail<ConfigError>(where.str(), "valid TOML: ", e.description());
        }
        for (const auto& o : overrides) apply_override(o);
    }

    [[nodiscard]] const fs::path& path() const { return path_; }
    [[nodiscard]] const toml::table& table() const { return table_; }
    /// The file's folder: relative paths in the configuration are relative to it.
    [[nodiscard]] fs::path folder() const { return path_.parent_path(); }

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
    [[nodiscard]] std::string where(const std::string& key) const { return path_.string() + ": " + key; }

    static std::string join(std::initializer_list<std::string_view> names) {
        std::string out;
        for (auto n : names) out += (out.empty() ? "" : ", ") + std::string(n);
        return out;
    }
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
    void apply_override(const std::string& assignment) {
        const auto eq = assignment.find('=');
        const auto dot = assignment.find('.');
        if (eq == std::string::npos || dot == std::string::npos || dot > eq)
            detail::fail<ConfigError>("--set " + assignment, "section.key=value");
        const std::string section = trim(assignment.substr(0, dot)), key = trim(assignment.substr(dot + 1, eq - dot - 1));
        toml::table parsed;
        try {
            parsed = toml::parse("value = " + assignment.substr(eq + 1), std::string_view("--set"));
        } catch (const toml::parse_error& e) {
            detail::fail<ConfigError>("--set " + assignment, "a TOML value after '=': ", e.description());
        }
        toml::table* target = table_[section].as_table();
        if (!target) {
            table_.insert_or_assign(section, toml::table{});
            target = table_[section].as_table();
        }
        parsed["value"].node()->visit([&](auto&& value) { target->insert_or_assign(key, value); });
    }
    static std::string trim(std::string s) {
        const auto first = s.find_first_not_of(" \t"), last = s.find_last_not_of(" \t");
        return first == std::string::npos ? std::string() : s.substr(first, last - first + 1);
    }

    fs::path path_;
    toml::table table_;
};

/// One [section] of a `ConfigFile`, read key by key with defaults, types and ranges checked.
class Section {
public:
    /// The section `name` (absent: every key takes its default); a key not in `keys` is an error.
    Section(const ConfigFile& file, std::string name, std::initializer_list<std::string_view> keys)
        : Section(file, name, file.table()[name].as_table(), keys) {}
    /// The table `table` of the file, named `name` in messages (e.g. "dm[2]" for the second [[dm]]).
    Section(const ConfigFile& file, std::string name, const toml::table* table, std::initializer_list<std::string_view> keys)
        : file_(file), name_(std::move(name)) {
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

    [[nodiscard]] bool has(const std::string& key) const { return node(key) != nullptr; }

    /// A number (integers accepted) satisfying `ok`, described by `expected`.
    template <class Ok>
    [[nodiscard]] double number(const std::string& key, double fallback, Ok ok, std::string_view expected) const {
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
        const toml::node* n = node(key);
        if (!n) return fallback;
        if (!n->is_integer()) detail::fail<ConfigError>(where(*n, key), expected, ConfigFile::type_name(*n));
        const std::int64_t v = n->as_integer()->get();
        if (!ok(v)) detail::fail<ConfigError>(where(*n, key), expected, v);
        return v;
    }
    [[nodiscard]] bool boolean(const std::string& key, bool fallback) const {
        const toml::node* n = node(key);
        if (!n) return fallback;
        if (!n->is_boolean()) detail::fail<ConfigError>(where(*n, key), "true or false", ConfigFile::type_name(*n));
        return n->as_boolean()->get();
    }
    /// One of `choices`.
    [[nodiscard]] std::string choice(const std::string& key, std::string fallback, std::initializer_list<std::string_view> choices) const {
        const toml::node* n = node(key);
        if (!n) return fallback;
        const std::string expected = "one of " + ConfigFile::join(choices);
        if (!n->is_string()) detail::fail<ConfigError>(where(*n, key), expected, ConfigFile::type_name(*n));
        const std::string v = n->as_string()->get();
        if (std::find(choices.begin(), choices.end(), v) == choices.end())
            detail::fail<ConfigError>(where(*n, key), expected, "\"" + v + "\"");
        return v;
    }
    /// A path to an existing file, relative to the configuration's folder; empty if the key is absent.
    [[nodiscard]] std::optional<fs::path> file(const std::string& key) const {
        const toml::node* n = node(key);
        if (!n) return std::nullopt;
        if (!n->is_string()) detail::fail<ConfigError>(where(*n, key), "a file name", ConfigFile::type_name(*n));
        fs::path p = n->as_string()->get();
        if (p.is_relative()) p = file_.folder() / p;
        std::error_code ec;
        if (!fs::is_regular_file(p, ec)) detail::fail<ConfigError>(where(*n, key), "an existing file", p.string());
        return p;
    }
    /// A folder's path, relative to the configuration's folder (it need not exist yet); empty if the key is absent.
    [[nodiscard]] std::optional<fs::path> folder(const std::string& key) const {
        const toml::node* n = node(key);
        if (!n) return std::nullopt;
        if (!n->is_string() || n->as_string()->get().empty()) detail::fail<ConfigError>(where(*n, key), "a folder name", ConfigFile::type_name(*n));
        fs::path p = n->as_string()->get();
        if (p.is_relative()) p = file_.folder() / p;
        return p;
    }
    /// The file `key` names; an error if the key is absent (`why` says when it is needed).
    [[nodiscard]] fs::path required_file(const std::string& key, std::string_view why) const {
        auto p = file(key);
        if (!p) detail::fail<ConfigError>(file_.where(name_ + "." + key), std::string("a FITS file name ") + std::string(why), "nothing");
        return *p;
    }
    /// Pairs of integers [[a, b], …], each satisfying `ok`.
    template <class Ok>
    [[nodiscard]] std::vector<std::pair<int, int>> pairs(const std::string& key, std::vector<std::pair<int, int>> fallback, Ok ok,
                                                         std::string_view expected) const {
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

    /// Throws a `ConfigError` for `key` of this section.
    [[noreturn]] void fail(const std::string& key, std::string_view expected, const std::string& got) const {
        const toml::node* n = node(key);
        detail::fail<ConfigError>(n ? where(*n, key) : file_.where(name_ + "." + key), expected, got);
    }

private:
    [[nodiscard]] const toml::node* node(const std::string& key) const { return table_ ? table_->get(key) : nullptr; }
    [[nodiscard]] std::string where(const toml::node& n, const std::string& key) const { return file_.where(n, name_ + "." + key); }

    const ConfigFile& file_;
    std::string name_;
    const toml::table* table_ = nullptr;
};

}  // namespace darkhole::program
