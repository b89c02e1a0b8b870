#include <doctest/doctest.h>

#include <algorithm>
#include <fstream>
#include <iterator>
#include <map>

#include "darkhole/experiment/experiment.hpp"
#include "test_support.hpp"

using namespace darkhole;

namespace {

/// A bench of the user's own: the simulation of the spec's truth behind a class the experiment room has never seen,
/// counting what it is asked.
struct OwnBench {
    SimulatedInstrument<LyotCoronagraph> simulation;
    long commands = 0;
    Image image(const Vector& command) {
        ++commands;
        return simulation.image(command);
    }
    [[nodiscard]] FocalGrid focal_grid() const { return simulation.focal_grid(); }
    [[nodiscard]] long images_taken() const { return commands; }
};

/// A band bench of the user's own: a camera per sub-band, each exposure's images together, as an IFS or a
/// dual-band imager gives them.
struct OwnBandBench {
    explicit OwnBandBench(BroadbandInstrument<LyotCoronagraph> s) : simulation(std::move(s)) {}
    BroadbandInstrument<LyotCoronagraph> simulation;
    long exposures = 0;
    std::vector<Image> last;
    std::vector<Image> images(const Vector& command) {
        ++exposures;
        return simulation.images(command);
    }
    Image image(const Vector& command) {
        last = images(command);
        return weighted_by_sub_band(simulation.truth().band(), last);
    }
    [[nodiscard]] const std::vector<Image>& last_sub_band_images() const { return last; }
    [[nodiscard]] FocalGrid focal_grid() const { return simulation.focal_grid(); }
};

/// Two runs' records: 3 each (2 iterations), the same measured means and commands to 1e-12.
void check_same_records(const std::vector<IterationRecord>& a, const std::vector<IterationRecord>& b) {
    REQUIRE(a.size() == 3);
    REQUIRE(b.size() == 3);
    for (std::size_t i = 0; i < a.size(); ++i) {
        CHECK(a[i].mean_normalized_intensity == doctest::Approx(b[i].mean_normalized_intensity).epsilon(1e-12).scale(0));
        CHECK((a[i].command - b[i].command).norm() <= 1e-12 * (1 + b[i].command.norm()));
    }
}

/// A small experiment: SPHERE at 64 pupil pixels on a 48-pixel detector, 2 iterations, 50 modes, the paper's
/// aberrations, photon noise (so that the images depend on the noise's draws too).
ExperimentSpec small_spec(const std::filesystem::path& dir, const std::string& extra = "", const std::vector<std::string>& set = {}) {
    const auto file = dir / "small.toml";
    std::ofstream(file) << "[optics]\npupil_pixels = 64\n" << extra
                        << "[detector]\npixels = 48\n[control]\nmodes = 50\niterations = 2\n[noise]\nphotons_per_second = 1e10\n";
    return spec_from_toml(ConfigFile(file, set));
}

}  // namespace

TEST_CASE("the experiment on an instrument of the user's own gives the records of the same experiment in process") {
    const auto dir = test::scratch("experiment_own_instrument");
    const ExperimentSpec spec = small_spec(dir);
    RunOptions o{.out = dir / "in_process", .checkpoint = false};
    const ExperimentResult in_process = run_experiment(spec, o);

    const auto model = spec.model<LyotCoronagraph>();
    OwnBench bench{SimulatedInstrument(model.with_aberrations(spec.truth_aberrations), spec.noise)};
    o.out = dir / "own";
    const ExperimentResult own = run_experiment(spec, model, bench, o);

    // the same images (same truth, same noise draws): the same measured means and commands
    check_same_records(own.records, in_process.records);
    // 2 probes: 2 x 2 + 1 images per iteration, and the first image
    CHECK(bench.commands == 1 + 2 * 5);
    CHECK(own.summary["images_taken"].get<long>() == 1 + 2 * 5);
    CHECK(own.summary["intensities_from"] == "the images the bench returned");
    CHECK(in_process.summary["intensities_from"] == "the simulation's noiseless images");
    CHECK(std::filesystem::exists(dir / "own" / "summary.json"));
    CHECK(own.summary["final_mean_normalized_intensity"].get<double>() < own.summary["initial_mean_normalized_intensity"].get<double>());
}

TEST_CASE("a band bench of the user's own, a camera per sub-band, gives the records of the same band in process") {
    const auto dir = test::scratch("experiment_own_band_instrument");
    // 3 sub-bands over 10 %, the model calibrated after iteration 1 from the sub-band cameras' images
    const ExperimentSpec spec = small_spec(dir, "bandwidth_fraction = 0.1\nwavelengths = 3\n[calibration]\nenabled = true\n", {"control.subbands=3"});
    RunOptions o{.out = dir / "in_process", .checkpoint = false};
    const ExperimentResult in_process = run_experiment(spec, o);

    const auto model = spec.model<LyotCoronagraph>();
    OwnBandBench bench(detail::experiment::simulated_band_instrument(spec, model));
    o.out = dir / "own";
    const ExperimentResult own = run_experiment(spec, model, bench, o);
    check_same_records(own.records, in_process.records);
    CHECK(own.records[1].calibrated);
    CHECK(bench.exposures == 1 + 2 * 5);
    CHECK(own.summary["intensities_from"] == "the images the bench returned");
    // the last image's sub-band images, as the bench's cameras took them
    REQUIRE(own.summary["iterations"].back()["sub_band_mean_normalized_intensity"].size() == 3);
    CHECK(own.summary["iterations"].back()["sub_band_mean_normalized_intensity"][1].get<double>() ==
          doctest::Approx(mean_normalized_intensity(bench.last[1], spec.dark_hole)).epsilon(1e-12).scale(0));
    CHECK(std::filesystem::exists(dir / "own" / "final_image_subbands.fits"));
}

TEST_CASE("the spec's simulated bench given as functions gives the records in process, in one wavelength and over a band") {
    const auto dir = test::scratch("experiment_function_instrument");
    for (const std::string& extra : {std::string(), std::string("bandwidth_fraction = 0.1\nwavelengths = 3\n")}) {
        CAPTURE(extra);
        const ExperimentSpec spec = small_spec(dir, extra, extra.empty() ? std::vector<std::string>{} : std::vector<std::string>{"control.subbands=3"});
        RunOptions o{.out = dir / "in_process", .checkpoint = false};
        const ExperimentResult in_process = run_experiment(spec, o);
        FunctionInstrument bench = simulated_bench(spec);
        CHECK(bench.cameras() == (extra.empty() ? 1u : 3u));
        o.out = dir / "functions";
        const ExperimentResult functions = run_experiment(spec, bench, o);
        REQUIRE(functions.records.size() == in_process.records.size());
        for (std::size_t i = 0; i < functions.records.size(); ++i) {
            CHECK(functions.records[i].mean_normalized_intensity == in_process.records[i].mean_normalized_intensity);
            CHECK(functions.records[i].command == in_process.records[i].command);
        }
        // the simulation's own count: the first image, then 2 probes x 2 signs + 1 per iteration
        CHECK(bench.images_taken() == 1 + 2 * 5);
    }
}

TEST_CASE("an instrument given as functions refuses what it cannot use, by name") {
    const FocalGrid grid(4.0, 8);
    CHECK_THROWS_WITH_AS(FunctionInstrument(grid, {}), doctest::Contains("FunctionInstrument take: expected a function"), Error);
    CHECK_THROWS_WITH_AS(FunctionInstrument(grid, [](const Vector&) { return std::vector<Image>{}; }, {0.5, -0.5}),
                         doctest::Contains("FunctionInstrument weights: expected finite, non-negative weights"), Error);
    FunctionInstrument two(grid, [](const Vector&) { return std::vector<Image>{Image::Ones(8, 8)}; }, {0.5, 0.5});
    CHECK_THROWS_WITH_AS((void)two.image(Vector::Zero(3)), doctest::Contains("FunctionInstrument images: expected 2 images (one per camera)"), Error);
    FunctionInstrument small(grid, [](const Vector&) { return std::vector<Image>{Image::Ones(8, 7)}; });
    CHECK_THROWS_WITH_AS((void)small.image(Vector::Zero(3)), doctest::Contains("FunctionInstrument image"), Error);
    // two cameras: the image is their light-weighted sum, each camera's image kept
    FunctionInstrument cube(grid, [](const Vector&) { return std::vector<Image>{Image::Constant(8, 8, 2.0), Image::Constant(8, 8, 4.0)}; }, {0.25, 0.75});
    CHECK(cube.image(Vector::Zero(3))(3, 3) == doctest::Approx(0.25 * 2 + 0.75 * 4).scale(0));
    CHECK(cube.last_sub_band_images().size() == 2);
    CHECK(cube.images_taken() == 1);
}

TEST_CASE("an instrument of the user's own is refused by name where the experiment cannot use it") {
    const auto dir = test::scratch("experiment_own_instrument_refused");
    const ExperimentSpec band = small_spec(dir, "bandwidth_fraction = 0.1\n");
    const auto model = band.model<LyotCoronagraph>();
    OwnBench bench{SimulatedInstrument(model, NoiseOptions{})};
    const RunOptions o{.out = dir / "out"};
    // one camera over a band: probing per sub-band (the default) needs a camera per sub-band
    CHECK_THROWS_WITH_AS(run_experiment(band, model, bench, o),
                         doctest::Contains("estimator.mode: expected \"broadband\" with an instrument of one camera"), ConfigError);
    const ExperimentSpec perfect = small_spec(dir, "bandwidth_fraction = 0.1\n[estimator]\nkind = \"perfect\"\n");
    OwnBandBench band_bench(detail::experiment::simulated_band_instrument(perfect, model));
    CHECK_THROWS_WITH_AS(run_experiment(perfect, model, band_bench, o),
                         doctest::Contains("estimator.kind: expected \"pairwise\" with an instrument of your own over a band"), ConfigError);
    // a camera of another size than the spec's detector
    const ExperimentSpec mono = small_spec(dir);
    const auto other = mono.model<LyotCoronagraph>();
    OwnBench wrong{SimulatedInstrument(OpticalModel<LyotCoronagraph>(
                                           LyotCoronagraph(mono.pupil_grid, FocalGrid(mono.detector.pixels_per_lambda_d(), 32), mono.fpm, mono.lyot_stop),
                                           mono.pupil * mono.apodizer, DeformableMirror(mono.pupil_grid, mono.dm), mono.wavelength_m),
                                       NoiseOptions{})};
    CHECK_THROWS_WITH_AS(run_experiment(mono, other, wrong, o), doctest::Contains("run_experiment instrument: expected images of the spec's detector size, 48 x 48"),
                         Error);
    CHECK_FALSE(std::filesystem::exists(dir / "out"));
}

TEST_CASE("--set reaches the tables of [[dm]] by number, and adds one past the last") {
    const auto dir = test::scratch("experiment_set_dm_tables");
    const auto file = dir / "one_dm.toml";
    std::ofstream(file) << "[optics]\npupil_pixels = 64\n[dm]\nactuators_across = 21\npitch = 0.05\n";
    // a second DM, 0.3 m out of the pupil, given by --set alone: it takes the default geometry, not the first DM's
    const ConfigFile two(file, {"optics.beam_diameter_m=0.04", "dm[2].distance_m=0.3", "dm[1].coupling=0.2"});
    const ExperimentSpec spec = spec_from_toml(two);
    REQUIRE(spec.dms.size() == 2);
    CHECK(spec.dms[0].actuators_across == 21);
    CHECK(spec.dms[0].coupling == doctest::Approx(0.2).scale(0));
    REQUIRE(spec.dm_distances_m.size() == 2);
    CHECK(spec.dm_distances_m[1] == doctest::Approx(0.3).scale(0));
    CHECK(spec.dms[1].actuators_across == DmGeometry{}.actuators_across);
    // without a [dm] section the default DM is the first table
    const auto bare = dir / "no_dm.toml";
    std::ofstream(bare) << "[optics]\npupil_pixels = 64\n";
    const ExperimentSpec added = spec_from_toml(ConfigFile(bare, {"optics.beam_diameter_m=0.04", "dm[2].distance_m=0.3"}));
    REQUIRE(added.dms.size() == 2);
    CHECK(added.dms[0].actuators_across == DmGeometry{}.actuators_across);
    CHECK(added.dm_distances_m[1] == doctest::Approx(0.3).scale(0));
    // a lone [[dm]] is reached with or without its number
    CHECK(spec_from_toml(ConfigFile(file, {"dm.pitch=0.048"})).dms[0].pitch == doctest::Approx(0.048).scale(0));
    CHECK(spec_from_toml(ConfigFile(file, {"dm[1].pitch=0.048"})).dms[0].pitch == doctest::Approx(0.048).scale(0));
    CHECK_THROWS_WITH_AS(ConfigFile(file, {"dm[3].distance_m=0.3"}), doctest::Contains("--set dm[3].distance_m=0.3: expected a table number up to 2"),
                         ConfigError);
    CHECK_THROWS_WITH_AS(ConfigFile(file, {"dm[0].pitch=0.05"}), doctest::Contains("expected section[n].key=value with n a table number from 1"),
                         ConfigError);
    CHECK_THROWS_WITH_AS(ConfigFile(file, {"dm[x].pitch=0.05"}), doctest::Contains("expected section[n].key=value with n a table number from 1"),
                         ConfigError);
    CHECK_THROWS_WITH_AS(ConfigFile(file, {"dm[2].distance_m=0.3", "dm.pitch=0.05"}),
                         doctest::Contains("--set dm.pitch=0.05: expected a table number, dm[n].pitch"), ConfigError);
    // a number on a section that takes one table is refused when the configuration is read
    CHECK_THROWS_WITH_AS(spec_from_toml(ConfigFile(file, {"optics[2].pupil_pixels=64"})), doctest::Contains("optics: expected a table [optics], got an array"),
                         ConfigError);
}

TEST_CASE("[calibration] search_pupil_pixels: the coarse search it sets up, and the values it refuses") {
    const auto file = test::scratch("experiment_search_pupil_pixels") / "coarse.toml";
    std::ofstream(file) << "[optics]\npupil_pixels = 128\n[calibration]\nenabled = true\n";
    const auto binning = [&](const std::string& value) {
        return spec_from_toml(ConfigFile(file, {"calibration.search_pupil_pixels=" + value})).control.calibration.coarse_binning;
    };
    CHECK(binning("64") == 2);
    CHECK(binning("32") == 4);
    // none unless the model is finer than the search: a small run keeps its own sampling
    CHECK(binning("0") == 1);
    CHECK(binning("128") == 1);
    CHECK(binning("256") == 1);
    CHECK_THROWS_WITH_AS(binning("48"), doctest::Contains("calibration.search_pupil_pixels: expected 0 (none) or 32 pupil pixels or more that divide"),
                         ConfigError);
    CHECK_THROWS_WITH_AS(binning("16"), doctest::Contains("calibration.search_pupil_pixels"), ConfigError);
    // the binned experiment: the same pupil and detector, a quarter of the pupil pixels, maps that pass as much light
    const ExperimentSpec spec = spec_from_toml(ConfigFile(file, {"calibration.search_pupil_pixels=64"}));
    const ExperimentSpec coarse = spec.binned_pupil(2);
    CHECK(coarse.pupil_grid.pixels_across() == 64);
    CHECK(coarse.pupil_grid.diameter_m() == spec.pupil_grid.diameter_m());
    CHECK(coarse.detector == spec.detector);
    CHECK(coarse.lyot_stop.sum() == doctest::Approx(spec.lyot_stop.sum() / 4).epsilon(1e-12).scale(0));
    CHECK(coarse.template model<LyotCoronagraph>().pupil_grid() == coarse.pupil_grid);
    // the patches of the probe images: where cheaper by default, always, never, nothing else
    const auto patches = [&](const std::string& value) {
        return spec_from_toml(ConfigFile(file, {"calibration.patch_propagation=" + value})).control.calibration.options.patch_propagation;
    };
    CHECK(spec.control.calibration.options.patch_propagation == CalibrationOptions::Patches::where_cheaper);
    CHECK(patches("\"always\"") == CalibrationOptions::Patches::always);
    CHECK(patches("\"never\"") == CalibrationOptions::Patches::never);
    CHECK_THROWS_WITH_AS(patches("\"sometimes\""), doctest::Contains("calibration.patch_propagation"), ConfigError);
    // the searches' tolerance: the library's by default, a fraction in [1e-15, 1) otherwise
    const auto tolerance = [&](const std::string& value) {
        return spec_from_toml(ConfigFile(file, {"calibration.tolerance=" + value})).control.calibration.options.tolerance;
    };
    CHECK(spec.control.calibration.options.tolerance == CalibrationOptions{}.tolerance);
    CHECK(tolerance("3e-2") == 3e-2);
    for (const std::string bad : {"0", "1", "-1e-3", "nan"})
        CHECK_THROWS_WITH_AS(tolerance(bad), doctest::Contains("calibration.tolerance: expected a relative decrease in [1e-15, 1)"), ConfigError);
}

TEST_CASE("[control] method = \"adjoint\": the run takes the steps of the Tikhonov EFC run without its Jacobian, and what it refuses") {
    const auto dir = test::scratch("experiment_adjoint");
    const auto file = dir / "small.toml";
    std::ofstream(file) << "[optics]\npupil_pixels = 64\n[detector]\npixels = 48\n[control]\nregularization = \"tikhonov\"\ntikhonov = 3e-2\n"
                           "iterations = 1\n";
    const auto run = [&](const std::string& method) {
        const ExperimentSpec spec = spec_from_toml(ConfigFile(file, {"control.method=\"" + method + "\""}));
        return run_experiment(spec, RunOptions{.out = dir / method, .checkpoint = false});
    };
    const ExperimentResult efc = run("efc"), adjoint = run("adjoint");
    // the same images until the first step; the steps then differ by the fast Jacobian's error and the solve's tolerance
    REQUIRE(adjoint.records.size() == 2);
    const Vector& a = adjoint.records[1].command;
    const Vector& b = efc.records[1].command;
    MESSAGE("first command, adjoint against Efc: ", (a - b).norm() / b.norm(), " relative");
    CHECK((a - b).norm() < 1e-4 * b.norm());
    CHECK(adjoint.summary["control_method"] == "adjoint");
    CHECK(adjoint.summary["decompositions"] == 0);
    CHECK(efc.summary["decompositions"] == 1);
    CHECK(adjoint.summary["iterations"][1]["adjoint"]["products"].get<int>() > 2);
    const auto refused = [&](const std::vector<std::string>& settings) { return spec_from_toml(ConfigFile(file, settings)); };
    CHECK_THROWS_WITH_AS(refused({"control.method=\"adjoint\"", "control.regularization=\"truncated_svd\""}),
                         doctest::Contains("control.method: expected \"efc\" unless regularization = \"tikhonov\""), ConfigError);
    CHECK_THROWS_WITH_AS(refused({"control.method=\"adjoint\"", "control.model_steps=2"}), doctest::Contains("control.model_steps"), ConfigError);
    CHECK_THROWS_WITH_AS(refused({"control.method=\"jacobian\""}), doctest::Contains("control.method"), ConfigError);
}

TEST_CASE("[maintenance]: after the loop the run holds the drifting dark hole, writes the series, and refuses what it cannot maintain") {
    const auto dir = test::scratch("experiment_maintenance");
    const auto file = dir / "small.toml";
    std::ofstream(file) << "[optics]\npupil_pixels = 64\n[detector]\npixels = 48\n[control]\nregularization = \"tikhonov\"\ntikhonov = 1e-2\n"
                           "iterations = 3\n[maintenance]\nenabled = true\nimages = 40\naverage_from = 15\nphotons_per_second = 1e9\n"
                           "drift_nm = 0.3\nflux_scan = [1e8]\n";
    const ExperimentSpec spec = spec_from_toml(ConfigFile(file, {}));
    const ExperimentResult result = run_experiment(spec, RunOptions{.out = dir / "run", .checkpoint = false});
    const nlohmann::json& m = result.summary["maintenance"];
    REQUIRE(m["runs"].size() == 4);
    std::map<std::string, nlohmann::json> runs;
    for (const auto& r : m["runs"]) runs[r["method"].get<std::string>()] = r;
    const double open = runs["open_loop"]["mean_dark_hole"], ekf = runs["ekf"]["mean_dark_hole"], perfect = runs["perfect"]["mean_dark_hole"];
    MESSAGE("maintained dark hole over images 16-40: open loop ", open, ", EKF ", ekf, ", perfect ", perfect, ", pair-wise ",
            runs["pairwise"]["mean_dark_hole"].get<double>());
    CHECK(ekf < open / 3);
    CHECK(perfect < ekf);
    CHECK(runs["ekf"]["estimation_images"] == 0);
    CHECK(runs["ekf"]["science_images"] == 40);
    CHECK(runs["pairwise"]["estimation_images"].get<long>() > 0);
    CHECK(runs["pairwise"]["estimation_images"].get<long>() + runs["pairwise"]["science_images"].get<long>() == 40);
    CHECK(m["flux_scan"].size() == 3);
    for (const char* f : {"maintenance.csv", "maintenance.png", "maintenance_flux.csv", "maintenance_flux.png"})
        CHECK(std::filesystem::file_size(dir / "run" / f) > 0);
    // one line per science image of each run (4 at the main flux, 3 in the scan) and a header
    std::ifstream csv(dir / "run" / "maintenance.csv");
    const auto lines = std::count(std::istreambuf_iterator<char>(csv), std::istreambuf_iterator<char>(), '\n');
    long science = 0;
    for (const auto* set : {&m["runs"], &m["flux_scan"]})
        for (const auto& r : *set) science += r["science_images"].get<long>();
    CHECK(lines == science + 1);
    const auto refused = [&](const std::vector<std::string>& settings) { return spec_from_toml(ConfigFile(file, settings)); };
    CHECK_THROWS_WITH_AS(refused({"control.method=\"adjoint\""}), doctest::Contains("maintenance.enabled"), ConfigError);
    CHECK_THROWS_WITH_AS(refused({"maintenance.dither_uncertainty=0"}), doctest::Contains("maintenance.dither_uncertainty"), ConfigError);
    CHECK_THROWS_WITH_AS(refused({"maintenance.flux_scan=[0]"}), doctest::Contains("maintenance.flux_scan"), ConfigError);
    CHECK_THROWS_WITH_AS(refused({"maintenance.average_from=40"}), doctest::Contains("maintenance.average_from"), ConfigError);
    // over a 10 % band: a camera and a filter per sub-band; broadband probing (one camera) is refused
    const std::vector<std::string> band = {"optics.bandwidth_nm=167", "control.subbands=2", "optics.wavelengths=2", "control.iterations=2",
                                           "maintenance.images=16", "maintenance.average_from=8", "maintenance.flux_scan=[]"};
    auto broadband = band;
    broadband.push_back("estimator.mode=\"broadband\"");
    CHECK_THROWS_WITH_AS(refused(broadband), doctest::Contains("maintenance.enabled"), ConfigError);
    const ExperimentResult over_band = run_experiment(refused(band), RunOptions{.out = dir / "band", .checkpoint = false});
    std::map<std::string, nlohmann::json> band_runs;
    for (const auto& r : over_band.summary["maintenance"]["runs"]) band_runs[r["method"].get<std::string>()] = r;
    const double band_open = band_runs["open_loop"]["mean_dark_hole"], band_ekf = band_runs["ekf"]["mean_dark_hole"];
    MESSAGE("over the band, images 9-16: open loop ", band_open, ", EKF ", band_ekf, " (estimate error ", band_runs["ekf"]["mean_estimate_relative_error"],
            "), perfect ", band_runs["perfect"]["mean_dark_hole"].get<double>());
    CHECK(band_ekf < band_open / 3);
    CHECK(band_runs["perfect"]["mean_dark_hole"].get<double>() < band_ekf);
    CHECK(band_runs["ekf"]["estimation_images"] == 0);
    CHECK(band_runs["ekf"]["mean_estimate_relative_error"].get<double>() < 1.0);
    CHECK(std::filesystem::file_size(dir / "band" / "maintenance.png") > 0);
}
