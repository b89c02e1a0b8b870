# Runs `darkhole simulate-bench` and `darkhole run` side by side on a bench-session configuration (execute_process
# starts the commands of one call together), at reduced size; the bench's tip-tilt loop holds the star on the mask.
# MODE=same: the detector where the model expects it and no centring; both must end cleanly, and the run's records
# must equal those of the same experiment run in process (the configuration's [instrument] and what follows replaced
# by the same truth as [aberrations]): the exchange must change nothing. MODE=map: the same with a command map of
# 1688 outputs for the 1681 heights (FITS_TOOL writes it), which the bench takes back to heights and refuses
# commands of any other length: the records must still be the in-process ones. MODE=timeout: the bench answers
# IMAGES images and goes away; the run must stop with exit 1 after timeout_s, naming the image it waited for and the
# inbox, and leave the checkpoint of its last finished iteration. MODE=resume: that, then a new bench and
# `darkhole run --resume`: the checkpoint's command goes to the bench first (a noiseless bench gives back the
# intensity recorded with it), and the records are the in-process ones. MODE=centre: the configuration's bench (the
# two-DM one in the suite), its detector shifted by (0.3, -0.2) px and turned by 0.5°; the run centres on satellite
# spots first: placement.json must put the star within 0.05 px and the rotation within 0.05°, and the final intensity
# must be within 2x of the in-process run's. MODE=placement: the same bench serves `darkhole centre` and then a run
# given its placement.json ([centring] placement_file), one process after the other: the numbering goes on across
# them, the run calibrates its model through the registration (the configuration's [calibration]), and the same
# checks hold. MODE=counts: a bench
# with photon noise whose images are detector counts (a flat, a dark rate, hot and dead pixels), its calibration frames
# written first by `simulate-bench --frames`; the run calibrates them ([calibration_frames]). The PSF frame is of the
# unaberrated optics, the simulation's own reference (a bench's frame through its aberrations makes normalised intensity
# relative to their lower peak, and the loop's path differs by that factor): the records must be the in-process run's
# (the same noise draws) to 1 %, scaled by the measured off-axis peak. MODE=band_centre: the band's bench session
# (three sub-band cameras here), its detector shifted and turned; the run centres on each sub-band camera's spots and
# calibrates every sub-band's model through its registration: the same placement checks, each sub-band's sampling
# within 0.5 % of scaling with λ, the maps written, and the final intensity within 2x of the in-process run's.
# MODE=band_counts: the band's bench in counts (each sub-band camera its own flat, dark rate and bad pixels, its
# share of the photons), its frames cubes written by `simulate-bench --frames`: each camera's measured off-axis peak
# must be its share of the photons, and the records the in-process run's to 1 % (without bad pixels, which would
# leave pixels out of one side only).
# Inputs: PROGRAM, FITS_TOOL, CONFIG, WORK, MODE, IMAGES.
cmake_policy(SET CMP0054 NEW)  # quoted strings are strings
file(REMOVE_RECURSE ${WORK})
file(MAKE_DIRECTORY ${WORK}/outbox ${WORK}/inbox)
set(small --set optics.pupil_pixels=64 --set detector.pixels=64 --set control.modes=300 --set control.iterations=2 --no-cache)
# The configuration calibrates its model from the bench's images. MODE=placement keeps that (the fit through the
# registration on a shifted, turned detector); the other modes test the exchange itself, and a calibration would
# triple their time and turn the last bits a command map's round trip changes into 1e-6 of the records (L-BFGS).
if(NOT MODE STREQUAL "placement" AND NOT MODE STREQUAL "band_centre")
  list(APPEND small --set calibration.enabled=false)
endif()
set(truth phase_rms_nm=50 amplitude_rms=0.05 seed=3 remove_tip_tilt=true)
set(bench_truth)
set(in_process_truth)
foreach(t IN LISTS truth)
  list(APPEND bench_truth --set simulated_bench.${t})
  list(APPEND in_process_truth --set aberrations.${t})
endforeach()
set(bench ${PROGRAM} simulate-bench ${CONFIG} --set optics.pupil_pixels=64 --set detector.pixels=64)
if(MODE STREQUAL "band_centre" OR MODE STREQUAL "band_counts")
  # three sub-bands of a wavelength each, a 21 x 21 DM (under the sanitizers the SPHERE DM's took 163 s)
  set(band --set control.subbands=3 --set optics.wavelengths=3 --set dm.actuators_across=21 --set dm.pitch=0.05 "--set" "dm.dead_actuators=[]"
      --set probes.ring_radius=7 --set dark_hole.width_lambda_d=16)
  if(MODE STREQUAL "band_centre")
    # one calibration (after iteration 1, at most 40 iterations): the test is of the registrations it fits through
    list(APPEND band --set calibration.iterations=40 --set calibration.every=0)
  endif()
  list(APPEND small ${band})
  list(APPEND bench ${band})
endif()
set(folders --set instrument.outbox=\"${WORK}/outbox\" --set instrument.inbox=\"${WORK}/inbox\")
if(MODE STREQUAL "centre" OR MODE STREQUAL "placement" OR MODE STREQUAL "band_centre")
  list(APPEND small --set control.iterations=4)
  if(MODE STREQUAL "centre")
    # the two-DM bench with two 21 x 21 DMs, not re-linearised: a decomposition of its 2748 actuators costs about 20 s
    # under the sanitizers, and the test is of the centring and the registration
    set(small_dms --set dm[1].actuators_across=21 --set dm[1].pitch=0.05 "--set" "dm[1].dead_actuators=[]" --set dm[2].actuators_across=21
        --set dm[2].pitch=0.05 --set probes.ring_radius=7 --set dark_hole.width_lambda_d=16)
    list(APPEND small --set control.relinearize_every=0 ${small_dms})
    list(APPEND bench ${small_dms})
  endif()
else()
  list(APPEND bench_truth --set simulated_bench.offset_x_px=0 --set simulated_bench.offset_y_px=0 --set simulated_bench.rotation_deg=0)
  list(APPEND folders --set centring.before_loop=false)
endif()
if(MODE STREQUAL "timeout" OR MODE STREQUAL "resume")
  set(bench_goes_away --set simulated_bench.images=${IMAGES})
  list(APPEND folders --set instrument.timeout_s=3)
endif()
if(MODE STREQUAL "counts" OR MODE STREQUAL "band_counts")
  set(photons 1e9)
  list(APPEND bench_truth --set simulated_bench.counts=true --set simulated_bench.photons_per_second=${photons}
       --set simulated_bench.psf_through_aberrations=false)
  list(APPEND in_process_truth --set noise.photons_per_second=${photons})
  if(MODE STREQUAL "band_counts")
    # no bad pixels: a NaN in any camera leaves that pixel out of the band's image and of its estimate, which moves
    # the loop's path by design (with the default ones, 9 % apart at iteration 2)
    list(APPEND bench_truth --set simulated_bench.bad_pixels=0)
  endif()
  execute_process(COMMAND ${bench} --frames ${WORK}/frames ${bench_truth}
                  RESULT_VARIABLE rc OUTPUT_VARIABLE frames_out ERROR_VARIABLE frames_err)
  if(NOT rc EQUAL 0)
    message(FATAL_ERROR "simulate-bench --frames failed (${rc}):\n${frames_out}\n${frames_err}")
  endif()
  foreach(f background flat psf)
    set(name ${f})
    if(f STREQUAL "psf")
      set(name off_axis_psf)
    endif()
    list(APPEND folders --set calibration_frames.${f}_file=\"${WORK}/frames/${name}.fits\")
  endforeach()
  list(APPEND folders --set calibration_frames.bad_pixel_file=\"${WORK}/frames/bad_pixels.fits\" --set calibration_frames.exposure_s=0.83)
endif()
if(MODE STREQUAL "map")
  execute_process(COMMAND ${FITS_TOOL} command-map ${WORK}/map.fits 1688 1681 7 RESULT_VARIABLE rc)
  if(NOT rc EQUAL 0)
    message(FATAL_ERROR "could not write the command map")
  endif()
  list(APPEND bench_truth --set command_map.file=\"${WORK}/map.fits\")
  list(APPEND folders --set command_map.file=\"${WORK}/map.fits\")
endif()
set(loop ${PROGRAM} run ${CONFIG} --out ${WORK}/out ${small} ${folders})
set(placement_json ${WORK}/out/placement.json)
if(MODE STREQUAL "placement")
  # centre, then run on its placement: two processes in turn, each argument quoted for sh
  set(placement_json ${WORK}/centre/placement.json)
  set(script "")
  foreach(arg IN ITEMS ${PROGRAM} centre ${CONFIG} --out ${WORK}/centre ${small} ${folders})
    string(APPEND script " '${arg}'")
  endforeach()
  string(APPEND script " &&")
  foreach(arg IN LISTS loop ITEMS --set centring.before_loop=false --set centring.placement_file=\"${placement_json}\")
    string(APPEND script " '${arg}'")
  endforeach()
  file(WRITE ${WORK}/session.sh "${script}\n")
  set(loop sh ${WORK}/session.sh)
endif()
execute_process(
  COMMAND ${bench} --outbox ${WORK}/outbox --inbox ${WORK}/inbox --timeout 300 ${bench_truth} ${bench_goes_away}
  COMMAND ${loop}
  RESULTS_VARIABLE results OUTPUT_VARIABLE out ERROR_VARIABLE err)
if(MODE STREQUAL "timeout" OR MODE STREQUAL "resume")
  if(NOT results STREQUAL "0;1")
    message(FATAL_ERROR "exit codes ${results} (bench;loop), expected 0;1 (the bench went away, the loop stopped cleanly):\n${out}\n${err}")
  endif()
  math(EXPR next "${IMAGES} + 1")
  if(NOT err MATCHES "image-0*${next}\\.fits" OR NOT err MATCHES "${WORK}/inbox")
    message(FATAL_ERROR "the loop's error does not name image ${next} in ${WORK}/inbox:\n${err}")
  endif()
  if(NOT EXISTS ${WORK}/out/checkpoint.fits)
    message(FATAL_ERROR "no checkpoint of the last finished iteration in ${WORK}/out:\n${out}")
  endif()
  message(STATUS "the loop stopped as it should:\n${err}")
  if(MODE STREQUAL "timeout")
    return()
  endif()
  # a new bench that stays, and the run resumed from its checkpoint
  execute_process(
    COMMAND ${bench} --outbox ${WORK}/outbox --inbox ${WORK}/inbox --timeout 300 ${bench_truth}
    COMMAND ${PROGRAM} run ${CONFIG} --out ${WORK}/out ${small} ${folders} --resume
    RESULTS_VARIABLE results OUTPUT_VARIABLE out ERROR_VARIABLE err)
  if(NOT results STREQUAL "0;0")
    message(FATAL_ERROR "exit codes ${results} (bench;loop) of the resumed session:\n${out}\n${err}")
  endif()
  if(NOT out MATCHES "sent to the bench again; mean normalised intensity ([0-9.e+-]+) now, ([0-9.e+-]+) at iteration")
    message(FATAL_ERROR "the resumed run did not send the checkpoint's command first:\n${out}")
  endif()
  if(NOT CMAKE_MATCH_1 STREQUAL CMAKE_MATCH_2)
    message(FATAL_ERROR "the re-sent command's image (${CMAKE_MATCH_1}) is not the checkpoint's (${CMAKE_MATCH_2}):\n${out}")
  endif()
endif()
if(NOT results STREQUAL "0;0")
  message(FATAL_ERROR "exit codes ${results} (bench;loop):\n${out}\n${err}")
endif()
if(MODE STREQUAL "band_centre")
  file(READ ${placement_json} placement_text)
  string(JSON cameras LENGTH "${placement_text}" sub_bands)
  string(JSON departure GET "${placement_text}" lambda_scaling_largest_departure)
  execute_process(COMMAND awk "BEGIN { print (${departure} < 0.005) ? 1 : 0 }" OUTPUT_VARIABLE scales OUTPUT_STRIP_TRAILING_WHITESPACE)
  if(NOT cameras EQUAL 3 OR NOT scales)
    message(FATAL_ERROR "placement.json has ${cameras} sub-band measurements (expected 3), the sampling departing ${departure} from λ-scaling:\n${placement_text}")
  endif()
  file(READ ${WORK}/out/summary.json summary)
  string(JSON calibrated GET "${summary}" iterations 1 calibrated)
  if(NOT calibrated OR NOT EXISTS ${WORK}/out/calibrated_phase_nm.fits)
    message(FATAL_ERROR "the band's run behind files did not calibrate after iteration 1 and write its maps:\n${out}")
  endif()
endif()
if(MODE STREQUAL "placement")
  file(READ ${WORK}/out/summary.json summary)
  string(JSON from GET "${summary}" centring read_from)
  if(NOT from STREQUAL placement_json)
    message(FATAL_ERROR "the run registered on ${from}, not on ${placement_json}:\n${out}")
  endif()
  # and calibrated its model through that registration, after iteration 1, writing the maps
  string(JSON calibrated GET "${summary}" iterations 1 calibrated)
  if(NOT calibrated OR NOT EXISTS ${WORK}/out/calibrated_phase_nm.fits OR NOT EXISTS ${WORK}/out/calibrated_log_amplitude.fits)
    message(FATAL_ERROR "the run behind files did not calibrate after iteration 1 and write its maps:\n${out}")
  endif()
endif()
if(MODE STREQUAL "centre" OR MODE STREQUAL "placement" OR MODE STREQUAL "band_centre")
  file(READ ${placement_json} placement_text)
  string(JSON dx GET "${placement_text}" star_offset_from_array_centre_px 0)
  string(JSON dy GET "${placement_text}" star_offset_from_array_centre_px 1)
  string(JSON rotation GET "${placement_text}" rotation_deg)
  execute_process(COMMAND awk "BEGIN { d = sqrt((${dx} - 0.3)^2 + (${dy} + 0.2)^2); r = ${rotation} - 0.5; if (r < 0) r = -r; print (d < 0.05 && r < 0.05) ? 1 : 0 }"
                  OUTPUT_VARIABLE close OUTPUT_STRIP_TRAILING_WHITESPACE)
  if(NOT close)
    message(FATAL_ERROR "centring found the star at (${dx}, ${dy}) px and the rotation ${rotation}°, for (0.3, -0.2) px and 0.5°")
  endif()
  message(STATUS "centring: star at (${dx}, ${dy}) px, rotation ${rotation}° (true: (0.3, -0.2) px, 0.5°)")
endif()
# the same experiment in process: the configuration up to its [instrument] section, the same truth as [aberrations]
file(READ ${CONFIG} text)
string(FIND "${text}" "\n[instrument]" at)
string(SUBSTRING "${text}" 0 ${at} text)
file(WRITE ${WORK}/in_process.toml "${text}\n")
execute_process(COMMAND ${PROGRAM} run ${WORK}/in_process.toml --out ${WORK}/in_process ${small} ${in_process_truth}
                RESULT_VARIABLE rc OUTPUT_VARIABLE out2 ERROR_VARIABLE err2)
if(NOT rc EQUAL 0)
  message(FATAL_ERROR "the in-process run failed (${rc}):\n${out2}\n${err2}")
endif()
file(READ ${WORK}/out/summary.json through_files)
file(READ ${WORK}/in_process/summary.json in_process)
if(MODE STREQUAL "counts" OR MODE STREQUAL "band_counts")
  if(MODE STREQUAL "band_counts")
    # each camera's peak is its sub-band's share of the photons (a third each: a flat spectrum over equal sub-bands),
    # which makes its images that sub-band's normalised intensity
    foreach(b RANGE 2)
      string(JSON peak GET "${through_files}" calibration_frames peak_counts_per_second ${b})
      execute_process(COMMAND awk "BEGIN { d = ${peak} / (${photons} / 3) - 1; if (d < 0) d = -d; print (d < 1e-6) ? 1 : 0 }"
                      OUTPUT_VARIABLE share OUTPUT_STRIP_TRAILING_WHITESPACE)
      if(NOT share)
        message(FATAL_ERROR "camera ${b}'s off-axis peak is ${peak} counts/s, not a third of ${photons}:\n${out}")
      endif()
    endforeach()
    set(scale 1)
  else()
    string(JSON peak GET "${through_files}" calibration_frames peak_counts_per_second)
    set(scale "${peak} / ${photons}")
  endif()
  string(JSON iterations LENGTH "${through_files}" iterations)
  math(EXPR last "${iterations} - 1")
  foreach(i RANGE ${last})
    string(JSON a GET "${through_files}" iterations ${i} measured_mean_normalized_intensity)
    string(JSON b GET "${in_process}" iterations ${i} measured_mean_normalized_intensity)
    execute_process(COMMAND awk "BEGIN { d = (${a} * ${scale} - ${b}) / ${b}; if (d < 0) d = -d; printf \"%.4f\", d }"
                    OUTPUT_VARIABLE d OUTPUT_STRIP_TRAILING_WHITESPACE)
    execute_process(COMMAND awk "BEGIN { print (${d} < 0.01) ? 1 : 0 }" OUTPUT_VARIABLE same OUTPUT_STRIP_TRAILING_WHITESPACE)
    message(STATUS "iteration ${i}: ${a} from counts (x ${scale} for the measured peak), ${b} normalised: ${d} apart")
    if(NOT same)
      message(FATAL_ERROR "iteration ${i}: ${a} from counts, ${b} from normalised images (x ${scale} for the measured peak)\n${out}")
    endif()
  endforeach()
  message(STATUS "${frames_out}\n${out}")
  return()
endif()
if(MODE STREQUAL "centre" OR MODE STREQUAL "placement" OR MODE STREQUAL "band_centre")
  string(JSON a GET "${through_files}" final_mean_normalized_intensity)
  string(JSON b GET "${in_process}" final_mean_normalized_intensity)
  execute_process(COMMAND awk "BEGIN { print (${a} < 2 * ${b}) ? 1 : 0 }" OUTPUT_VARIABLE deep OUTPUT_STRIP_TRAILING_WHITESPACE)
  if(NOT deep)
    message(FATAL_ERROR "registered on the measured placement the run ended at ${a}; in process, the detector where the model expects it, at ${b}")
  endif()
  message(STATUS "final mean normalised intensity ${a} centred and registered, ${b} in process\n${out}")
  return()
endif()
include(${CMAKE_CURRENT_LIST_DIR}/session_checks.cmake)
check_same_records("${through_files}" "${in_process}" ${FITS_TOOL} 1e-9 "${out}")
check_inbox_empty(${WORK}/inbox)
message(STATUS "${out}")
