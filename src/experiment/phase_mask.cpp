// The experiment room's templates for the phase-mask coronagraphs (vortex, four-quadrant), compiled once for every
// program of this build (DARKHOLE_EXPERIMENT_COMPILED; see run.hpp).
#include "darkhole/experiment/run.hpp"

namespace darkhole::detail::experiment {
template ExperimentResult run_as<PhaseMask, TruncatedSvd>(const ExperimentSpec&, const RunOptions&);
template ExperimentResult run_as<PhaseMask, Tikhonov>(const ExperimentSpec&, const RunOptions&);
template void jacobian_as<PhaseMask>(const ExperimentSpec&, const RunOptions&);
template void probes_as<PhaseMask>(const ExperimentSpec&, const RunOptions&);
template void centre_as<PhaseMask>(const ExperimentSpec&, const RunOptions&);
template void simulate_bench_as<PhaseMask>(const ExperimentSpec&, const RunOptions&);
template ExperimentResult on_function_instrument<PhaseMask>(const ExperimentSpec&, FunctionInstrument&, const RunOptions&);
template FunctionInstrument simulated_bench_of<PhaseMask>(const ExperimentSpec&);
}  // namespace darkhole::detail::experiment
