# Runs file_bench_simulator (SIMULATOR, SIMULATOR_ARGS) and `darkhole run` on a bench session's configuration (PROGRAM,
# CONFIG, ARGS; its [centring] before_loop finds the star) side by side: execute_process starts the commands of one call
# together. Checks that both end cleanly, that centring
# found the placement the simulator was given (OFFSET_X, OFFSET_Y px, ROTATION degrees) and that the loop dug.
file(REMOVE_RECURSE ${WORK})
file(MAKE_DIRECTORY ${WORK}/outbox ${WORK}/inbox)
execute_process(
  COMMAND ${SIMULATOR} --outbox ${WORK}/outbox --inbox ${WORK}/inbox --offset-x ${OFFSET_X} --offset-y ${OFFSET_Y} --rotation ${ROTATION} ${SIMULATOR_ARGS}
  COMMAND ${PROGRAM} run ${CONFIG} --set instrument.outbox='${WORK}/outbox' --set instrument.inbox='${WORK}/inbox' --out ${WORK}/out ${ARGS}
  RESULTS_VARIABLE results OUTPUT_VARIABLE out ERROR_VARIABLE err)
if(NOT results STREQUAL "0;0")
  message(FATAL_ERROR "exit codes ${results} (simulator;loop):\n${out}\n${err}")
endif()
file(READ ${WORK}/out/summary.json summary)
string(JSON x GET "${summary}" centring star_offset_from_array_centre_px 0)
string(JSON y GET "${summary}" centring star_offset_from_array_centre_px 1)
string(JSON rotation GET "${summary}" centring rotation_deg)
string(JSON before GET "${summary}" initial_mean_normalized_intensity)
string(JSON after GET "${summary}" final_mean_normalized_intensity)
# CMake's math() is integer-only: compare in thousandths of a pixel and of a degree.
foreach(pair "x;${x};${OFFSET_X};100" "y;${y};${OFFSET_Y};100" "rotation;${rotation};${ROTATION};50")
  list(GET pair 0 name)
  list(GET pair 1 found)
  list(GET pair 2 true)
  list(GET pair 3 tolerance)
  execute_process(COMMAND awk "BEGIN { d = (${found} - (${true})) * 1000; if (d < 0) d = -d; print int(d) }" OUTPUT_VARIABLE milli OUTPUT_STRIP_TRAILING_WHITESPACE)
  if(milli GREATER tolerance)
    message(FATAL_ERROR "centring: ${name} found ${found}, true ${true} (off by ${milli}/1000, tolerance ${tolerance}/1000)\n${out}")
  endif()
endforeach()
execute_process(COMMAND awk "BEGIN { print (${after} < 0.5 * ${before}) ? 1 : 0 }" OUTPUT_VARIABLE dug OUTPUT_STRIP_TRAILING_WHITESPACE)
if(NOT dug)
  message(FATAL_ERROR "the loop did not dig: ${before} -> ${after}\n${out}")
endif()
foreach(f satellite_spots.fits satellite_spots.png final_image.fits contrast_curves.csv)
  if(NOT EXISTS ${WORK}/out/${f})
    message(FATAL_ERROR "missing output ${WORK}/out/${f}\n${out}")
  endif()
endforeach()
include(${CMAKE_CURRENT_LIST_DIR}/../darkhole/tests/session_checks.cmake)
check_inbox_empty(${WORK}/inbox)
message(STATUS "centring found (${x}, ${y}) px and ${rotation} degrees for (${OFFSET_X}, ${OFFSET_Y}) and ${ROTATION}; ${before} -> ${after}\n${out}")
