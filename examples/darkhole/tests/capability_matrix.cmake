# One cell of the capability matrix: `darkhole run` on matrix_bench.toml with the cell's DMs, light, coronagraph,
# calibration and instrument, at the bench's reduced size (2 iterations). A cell that runs must dig by DEEPER_BY; behind
# files (`darkhole simulate-bench` beside the run, the same truth as in process) its records must also equal those of
# its in-process twin (TWIN, the twin's work folder: the exchange must change nothing). A cell given REFUSE (a regex)
# must end in a clean error (exit 1) that matches it, before anything is written.
# Inputs: PROGRAM, FITS_TOOL, CONFIG, WORK, CELL (dms;light;fpm;calibration;instrument, e.g. 2;band;vortex;on;files),
# DEEPER_BY, TWIN (files cells), REFUSE (refused cells).
cmake_policy(SET CMP0054 NEW)  # quoted strings are strings
list(GET CELL 0 dms)
list(GET CELL 1 light)
list(GET CELL 2 fpm)
list(GET CELL 3 calibration)
list(GET CELL 4 instrument)
file(REMOVE_RECURSE ${WORK})
file(MAKE_DIRECTORY ${WORK})
set(assignments)
if(dms EQUAL 2)  # a second DM of the same geometry, 0.6 m after the pupil
  foreach(key actuators_across=17 pitch=0.0625 coupling=0.3 dead_actuators=[] distance_m=0.6)
    list(APPEND assignments dm[2].${key})
  endforeach()
endif()
if(light STREQUAL "band")  # a 10 % band: two sub-band cameras, two wavelengths each
  list(APPEND assignments optics.bandwidth_fraction=0.1 control.subbands=2 optics.wavelengths=4)
endif()
if(fpm STREQUAL "vortex")  # a charge-2 vortex on the clear pupil, no apodizer
  list(APPEND assignments fpm.kind=\"vortex\" fpm.charge=2 apodizer.kind=\"none\")
endif()
if(calibration STREQUAL "on")  # the model's aberrations fitted after the first iteration
  list(APPEND assignments calibration.enabled=true)
endif()
set(sets)
foreach(a IN LISTS assignments)
  list(APPEND sets --set ${a})
endforeach()
# for the Python matrix (python/tests/matrix): the cell's overrides, one a line, and what a refusal must say
string(REPLACE ";" "\n" lines "${assignments}")
file(WRITE ${WORK}/overrides.txt "${lines}\n")
if(DEFINED REFUSE)
  file(WRITE ${WORK}/refuse.txt "${REFUSE}")
endif()
file(READ ${CONFIG} text)
set(truth "phase_rms_nm = 30\namplitude_rms = 0.03\nseed = 3\nremove_tip_tilt = true\n")
if(NOT text MATCHES "phase_rms_nm = 30\namplitude_rms = 0.03\nseed = 3\nremove_tip_tilt = true\n")
  message(FATAL_ERROR "${CONFIG}'s [aberrations] are not the truth this script gives the simulated bench")
endif()
if(instrument STREQUAL "files")
  file(MAKE_DIRECTORY ${WORK}/outbox ${WORK}/inbox)
  string(APPEND text "\n[instrument]\nkind = \"files\"\noutbox = \"${WORK}/outbox\"\ninbox = \"${WORK}/inbox\"\ntimeout_s = 120\n"
                     "\n[simulated_bench]\n${truth}offset_x_px = 0\noffset_y_px = 0\nrotation_deg = 0\n")
  string(REGEX REPLACE "\n\\[aberrations\\][^[]*" "\n" text "${text}")  # a bench keeps its truth to itself
endif()
set(config ${WORK}/cell.toml)
file(WRITE ${config} "${text}")
set(out ${WORK}/out)
# one Jacobian cache for every cell (keyed by the model: twins and the Python matrix reuse what a cell computed)
get_filename_component(cells ${WORK} DIRECTORY)
set(loop ${PROGRAM} run ${config} --out ${out} --cache-dir ${cells}/matrix_jacobian_cache ${sets})
if(DEFINED REFUSE)  # exit 1, a message matching REFUSE, no output folder
  set(ARGS run ${config} --no-cache ${sets})
  set(OUT ${out})
  set(REGEX "${REFUSE}")
  include(${CMAKE_CURRENT_LIST_DIR}/../../expect_failure.cmake)
  return()
endif()
if(instrument STREQUAL "files")
  execute_process(
    # quiet: execute_process pipes the bench's output into the loop, which may be gone when the bench prints its last line
    COMMAND ${PROGRAM} simulate-bench ${config} --outbox ${WORK}/outbox --inbox ${WORK}/inbox --timeout 120 --quiet ${sets}
    COMMAND ${loop}
    RESULTS_VARIABLE results OUTPUT_VARIABLE stdout ERROR_VARIABLE stderr)
  if(NOT results STREQUAL "0;0")
    message(FATAL_ERROR "exit codes ${results} (bench;loop) in the cell ${CELL}:\n${stdout}\n${stderr}")
  endif()
else()
  execute_process(COMMAND ${loop} RESULT_VARIABLE rc OUTPUT_VARIABLE stdout ERROR_VARIABLE stderr)
  if(NOT rc EQUAL 0)
    message(FATAL_ERROR "the cell ${CELL} failed (${rc}):\n${stdout}\n${stderr}")
  endif()
endif()
include(${CMAKE_CURRENT_LIST_DIR}/../../check_deeper.cmake)
check_deeper(${out}/summary.json ${FITS_TOOL} ${DEEPER_BY} "${stdout}")
file(READ ${out}/summary.json summary)
if(calibration STREQUAL "on")
  string(JSON functions ERROR_VARIABLE none GET "${summary}" calibration basis_functions)
  if(none OR NOT functions GREATER 0)
    message(FATAL_ERROR "the cell ${CELL} calibrates, and summary.json records no calibration:\n${stdout}")
  endif()
  foreach(f calibrated_phase_nm.fits calibrated_log_amplitude.fits)
    if(NOT EXISTS ${out}/${f})
      message(FATAL_ERROR "the cell ${CELL} calibrates, and wrote no ${f}")
    endif()
  endforeach()
  if(instrument STREQUAL "simulated")
    # 5 L-BFGS iterations on 6 images know the phase better than the ideal model's zero map does (measured 0.71-0.91
    # of the true rms); the log-amplitude they do not yet (1.06-1.26), so only the phase is held to it
    include(${CMAKE_CURRENT_LIST_DIR}/../../check_calibration.cmake)
    check_against_truth("${summary}" phase 1.0 "the cell ${CELL}")
  endif()
endif()
if(instrument STREQUAL "files")
  include(${CMAKE_CURRENT_LIST_DIR}/session_checks.cmake)
  file(READ ${TWIN}/out/summary.json twin)
  check_same_records("${summary}" "${twin}" ${FITS_TOOL} 1e-9 "${stdout}")
  check_inbox_empty(${WORK}/inbox)
endif()
message(STATUS "${stdout}")
