# The calibration against a truth given as FITS maps whose spectra are not the generator's default (phase ∝ f^-3,
# log-amplitude ∝ f^-1): `darkhole run` at reduced size, then each calibrated map's error, in the band the detector
# sees, must be at most a quarter of the true map's rms there. Inputs: PROGRAM, FITS_TOOL, CONFIG, WORK.
file(REMOVE_RECURSE ${WORK})
file(MAKE_DIRECTORY ${WORK})
execute_process(COMMAND ${FITS_TOOL} screen ${WORK}/phase_nm.fits 96 70 3 11 RESULT_VARIABLE rc1)
execute_process(COMMAND ${FITS_TOOL} screen ${WORK}/log_amplitude.fits 96 0.08 1 12 RESULT_VARIABLE rc2)
if(NOT rc1 EQUAL 0 OR NOT rc2 EQUAL 0)
  message(FATAL_ERROR "fits_tool screen failed")
endif()
execute_process(COMMAND ${PROGRAM} run ${CONFIG} --out ${WORK}/out --no-cache --quiet
                --set optics.pupil_pixels=96 --set detector.pixels=64 --set control.iterations=4 --set control.modes=300
                --set calibration.every=1 --set dark_hole.depth_lambda_d=6 --set dark_hole.width_lambda_d=12
                --set "aberrations.kind=\"fits\"" --set "aberrations.phase_file=\"${WORK}/phase_nm.fits\""
                --set "aberrations.log_amplitude_file=\"${WORK}/log_amplitude.fits\""
                RESULT_VARIABLE rc OUTPUT_VARIABLE stdout ERROR_VARIABLE stderr)
if(NOT rc EQUAL 0)
  message(FATAL_ERROR "darkhole run failed (${rc}):\n${stdout}\n${stderr}")
endif()
file(READ ${WORK}/out/summary.json summary)
include(${CMAKE_CURRENT_LIST_DIR}/../../check_calibration.cmake)
foreach(map phase log_amplitude)
  check_against_truth("${summary}" ${map} 0.25 "${stdout}")
endforeach()
