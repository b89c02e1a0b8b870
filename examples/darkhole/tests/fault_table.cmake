# A bench that misbehaves (`darkhole simulate-bench --fault`), each case once, against a clean session on the same
# configuration (sphere_file_bench.toml at 64 px, the detector where the model expects it, no calibration):
# - wrong_size, stale, old_sequence, late: the run stops (exit 1) with an error naming the image and what was wrong
#   (its size, its CMDHASH, its SEQUENCE, the timeout), keeps the checkpoint of its last finished iteration and writes
#   no summary; `darkhole run --resume` on a bench that behaves then ends with the clean session's records: nothing
#   lost, no image used for the wrong command;
# - nan_pixels, saturated (with [estimator] saturation): the run goes on, leaves the pixels out of that iteration's
#   estimate and counts them (the record's bad_pixels), and ends;
# - restart: the bench goes away after 8 images and a new one starts while the loop waits: the clean records;
# - a loop whose commands are laid out for other DMs than the bench's (DM 1 and DM 2 swapped, the same count of
#   heights): the bench refuses the first command by name and applies nothing; the loop stops on its timeout.
# Inputs: PROGRAM, FITS_TOOL, CONFIG, WORK.
cmake_policy(SET CMP0054 NEW)
include(${CMAKE_CURRENT_LIST_DIR}/session_checks.cmake)
file(REMOVE_RECURSE ${WORK})
# a 21 x 21 DM (SPHERE's is 41 x 41): every start decomposes the Jacobian, and the faults are the exchange's
set(size --set optics.pupil_pixels=64 --set detector.pixels=64 --set dm.actuators_across=21 --set dm.pitch=0.05 --set "dm.dead_actuators=[]")
set(common ${size} --set control.modes=200 --set control.iterations=3 --set calibration.enabled=false
    --set simulated_bench.offset_x_px=0 --set simulated_bench.offset_y_px=0 --set simulated_bench.rotation_deg=0
    --set centring.before_loop=false --set instrument.timeout_s=4 --set estimator.saturation=0.5)
# image 8 is in iteration 2 (image 1 before the loop, five per iteration: two probe pairs and the corrected image)
set(at 8)

# session(NAME FAULT [run options...]): a bench playing FAULT (quiet: execute_process pipes its output into the
# loop, which may be gone when it prints) and a run, side by side, on the folders and output folder
# in WORK/NAME; the loop's wrapper writes `stop` when it ends, whatever its exit, so that the bench ends too. The
# caller's `bench_args` go to the bench only. Sets NAME_results, NAME_out, NAME_err.
function(session name fault)
  set(dir ${WORK}/${name})
  file(MAKE_DIRECTORY ${dir}/outbox ${dir}/inbox)
  set(folders --set "instrument.outbox=\"${dir}/outbox\"" --set "instrument.inbox=\"${dir}/inbox\"")
  set(bench ${PROGRAM} simulate-bench ${CONFIG} --outbox ${dir}/outbox --inbox ${dir}/inbox --timeout 60 --quiet ${common} ${bench_args} --fault ${fault} --fault-at ${at})
  if(fault STREQUAL "restart")
    # the first bench goes away after 8 images, a second takes over
    set(script "")
    foreach(arg IN LISTS bench)
      string(APPEND script " '${arg}'")
    endforeach()
    string(REPLACE "'--fault' 'restart'" "'--fault' 'none'" script "${script}")
    file(WRITE ${dir}/benches.sh "${script} --set simulated_bench.images=8 && ${script}\n")
    set(bench sh ${dir}/benches.sh)
  endif()
  set(script "")
  foreach(arg IN ITEMS ${PROGRAM} run ${CONFIG} --out ${dir}/out ${common} ${folders} ${ARGN})
    string(APPEND script " '${arg}'")
  endforeach()
  file(WRITE ${dir}/loop.sh "${script}\nrc=$?\ntouch '${dir}/outbox/stop'\nexit $rc\n")
  execute_process(COMMAND ${bench} COMMAND sh ${dir}/loop.sh RESULTS_VARIABLE results OUTPUT_VARIABLE out ERROR_VARIABLE err)
  set(${name}_results "${results}" PARENT_SCOPE)
  set(${name}_out "${out}" PARENT_SCOPE)
  set(${name}_err "${err}" PARENT_SCOPE)
endfunction()

session(clean none)
if(NOT clean_results STREQUAL "0;0")
  message(FATAL_ERROR "the clean session failed (${clean_results}):\n${clean_out}\n${clean_err}")
endif()
file(READ ${WORK}/clean/out/summary.json clean)

# the faults that stop the run: what the error must name
set(stops wrong_size "image-0*${at}\\.fits: expected one 64 x 64 image on the detector grid"
          stale "image-0*${at}\\.fits CMDHASH: expected [0-9a-f]+, the digest of command ${at}"
          old_sequence "image-0*${at}\\.fits: expected SEQUENCE = ${at}"
          late "image-0*${at}\\.fits: expected the bench's image within 4")
set(table "")
while(stops)
  list(POP_FRONT stops fault pattern)
  session(${fault} ${fault})
  if(NOT ${fault}_results STREQUAL "0;1")
    message(FATAL_ERROR "${fault}: exit codes ${${fault}_results} (bench;loop), expected 0;1:\n${${fault}_out}\n${${fault}_err}")
  endif()
  if(NOT "${${fault}_err}" MATCHES "${pattern}")
    message(FATAL_ERROR "${fault}: the run's error does not say /${pattern}/:\n${${fault}_err}")
  endif()
  if(NOT EXISTS ${WORK}/${fault}/out/checkpoint.fits OR EXISTS ${WORK}/${fault}/out/summary.json)
    message(FATAL_ERROR "${fault}: a stopped run must keep its checkpoint and write no summary:\n${${fault}_out}")
  endif()
  string(STRIP "${${fault}_err}" said)
  # resumed on the same folders with a bench that behaves: the clean records
  session(${fault} none --resume)
  if(NOT ${fault}_results STREQUAL "0;0")
    message(FATAL_ERROR "${fault}: the resumed session failed (${${fault}_results}):\n${${fault}_out}\n${${fault}_err}")
  endif()
  set(dir ${WORK}/${fault})
  set(out "${${fault}_out}")
  file(READ ${dir}/out/summary.json resumed)
  check_same_records("${resumed}" "${clean}" ${FITS_TOOL} 1e-12 "${fault}, resumed:\n${out}")
  string(APPEND table "${fault}: stopped, exit 1: ${said}; resumed: the clean records\n")
endwhile()

# the faults the run goes on through: the pixels left out and counted in that iteration
foreach(fault nan_pixels saturated)
  session(${fault} ${fault})
  if(NOT ${fault}_results STREQUAL "0;0")
    message(FATAL_ERROR "${fault}: exit codes ${${fault}_results}, expected 0;0:\n${${fault}_out}\n${${fault}_err}")
  endif()
  file(READ ${WORK}/${fault}/out/summary.json summary)
  string(JSON bad GET "${summary}" iterations 2 bad_pixels)
  string(JSON clean_bad GET "${clean}" iterations 2 bad_pixels)
  if(NOT bad GREATER_EQUAL 20 OR NOT clean_bad EQUAL 0)
    message(FATAL_ERROR "${fault}: iteration 2 left out ${bad} pixels (the clean session: ${clean_bad}); expected the 20 played")
  endif()
  string(APPEND table "${fault}: went on, iteration 2 left ${bad} pixels out of its estimate\n")
endforeach()

session(restart restart --set instrument.timeout_s=60)  # the second bench starts within a minute
if(NOT restart_results STREQUAL "0;0")
  message(FATAL_ERROR "restart: exit codes ${restart_results}, expected 0;0:\n${restart_out}\n${restart_err}")
endif()
file(READ ${WORK}/restart/out/summary.json restarted)
check_same_records("${restarted}" "${clean}" ${FITS_TOOL} 1e-12 "restart:\n${restart_out}")
string(APPEND table "restart: the loop waited, the new bench answered, the clean records\n")

# DM 1 of 17 x 17 and DM 2 of 21 x 21 in the loop, the other way round on the bench: 730 heights either way
set(bench_args --set "dm[2].actuators_across=17" --set "dm[2].pitch=0.0625" --set "dm[2].dead_actuators=[]")
session(layout none --set dm.actuators_across=17 --set dm.pitch=0.0625 --set "dm[2].actuators_across=21" --set "dm[2].pitch=0.05"
        --set "dm[2].dead_actuators=[]")
unset(bench_args)
set(pattern "command 1 NDM: expected the bench's DM ranges \\(2 DMs of 441 289 actuators\\), got 2 DMs of 289 441 actuators")
if(NOT layout_results STREQUAL "1;1" OR NOT "${layout_err}" MATCHES "${pattern}" OR NOT "${layout_err}" MATCHES "expected the bench's image within 4")
  message(FATAL_ERROR "layout: expected exit codes 1;1 (bench;loop), the bench saying /${pattern}/ and the loop its timeout; got "
                      "${layout_results}:\n${layout_out}\n${layout_err}")
endif()
file(GLOB answered ${WORK}/layout/inbox/image-*)
if(answered OR EXISTS ${WORK}/layout/out/summary.json)
  message(FATAL_ERROR "layout: the bench answered a command laid out for other DMs (${answered}), or the run wrote a summary")
endif()
string(APPEND table "layout: the bench refused command 1 by name (DM ranges 289 441 for its 441 289) and applied nothing; the loop stopped on its timeout\n")
message(STATUS "fault table:\n${table}")
