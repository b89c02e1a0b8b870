// The experiment room's templates for the Lyot coronagraph (the APLC), compiled once for every program of this build
// (DARKHOLE_EXPERIMENT_COMPILED; see run.hpp). One translation unit per policy: split further (by regularisation),
// each unit instantiated the policy's model, estimators, calibration and instruments again, and the four units took
// 2.7x the compile time of one (measured: 620 s against 232 s of CPU in the Release build).
#include "darkhole/experiment/run.hpp"

namespace darkhole::detail::experiment {
template ExperimentResult run_as<LyotCoronagraph, TruncatedSvd>(const ExperimentSpec&, const RunOptions&);
template ExperimentResult run_as<LyotCoronagraph, Tikhonov>(const ExperimentSpec&, const RunOptions&);
template void jacobian_as<LyotCoronagraph>(const ExperimentSpec&, const RunOptions&);
template void probes_as<LyotCoronagraph>(const ExperimentSpec&, const RunOptions&);
template void centre_as<LyotCoronagraph>(const ExperimentSpec&, const RunOptions&);
template void simulate_bench_as<LyotCoronagraph>(const ExperimentSpec&, const RunOptions&);
template ExperimentResult on_function_instrument<LyotCoronagraph>(const ExperimentSpec&, FunctionInstrument&, const RunOptions&);
template FunctionInstrument simulated_bench_of<LyotCoronagraph>(const ExperimentSpec&);
}  // namespace darkhole::detail::experiment
