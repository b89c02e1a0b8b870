#pragma once
// Room `experiment` (needs darkhole::io, nlohmann-json and toml++; target darkhole::experiment): an experiment as
// data (`ExperimentSpec`), read from a TOML file, built and run with the standard outputs. What every front-end
// (the `darkhole` program, Python, an instrument's own software) shares.
#include "darkhole/experiment/outputs.hpp"
#include "darkhole/experiment/run.hpp"
#include "darkhole/experiment/spec.hpp"
#include "darkhole/experiment/toml.hpp"
