find_package(CLI11 REQUIRED)

add_executable(coronagraph_images coronagraph_images/main.cpp)
target_link_libraries(coronagraph_images PRIVATE darkhole::darkhole darkhole::io CLI11::CLI11)
find_package(nlohmann_json REQUIRED)

# Its correction is the experiment of a shipped configuration (configs/sphere_deep.toml or sphere_paper.toml).
add_executable(sphere_on_sky sphere_on_sky/main.cpp)
target_link_libraries(sphere_on_sky PRIVATE darkhole::experiment_compiled CLI11::CLI11)
target_compile_definitions(sphere_on_sky PRIVATE DARKHOLE_CONFIGS_DIR="${CMAKE_CURRENT_SOURCE_DIR}/configs")

# A laboratory bench assembled in user code: clear pupil, vortex / four-quadrant / its own coronagraph, Kilo-DM.
add_executable(custom_bench custom_bench/main.cpp)
target_link_libraries(custom_bench PRIVATE darkhole::darkhole darkhole::io CLI11::CLI11 nlohmann_json::nlohmann_json)

# A simulated bench behind the file exchange (the loop's side is darkhole/io/file_exchange.hpp).
add_executable(file_bench_simulator file_bench_simulator/main.cpp)
target_link_libraries(file_bench_simulator PRIVATE darkhole::darkhole darkhole::io CLI11::CLI11)

# The `darkhole` program: experiments described by TOML files (toml++), installed with the library.
find_package(tomlplusplus REQUIRED)
add_executable(darkhole_program darkhole/main.cpp)
set_target_properties(darkhole_program PROPERTIES OUTPUT_NAME darkhole)
target_link_libraries(darkhole_program PRIVATE darkhole::experiment_compiled CLI11::CLI11)
install(TARGETS darkhole_program RUNTIME DESTINATION ${CMAKE_INSTALL_BINDIR})

# The examples run, at reduced sampling, as part of the test suite; their outputs are checked by check_outputs.cmake,
# and the dark hole must dig: DEEPER_BY is the factor the final mean must lie below the first image's, about 2/3 of
# what the run measured on 2026-12-18 (given beside each).
if(DARKHOLE_BUILD_TESTS)
  # Flags that do not fit together: each case "name|arg,arg,...|regex" must end in a clean error (exit 1) whose
  # message matches the regex, and leave no output folder (expect_failure.cmake).
  function(add_refusal_tests target prefix)
    foreach(case IN LISTS ARGN)
      string(REPLACE "|" ";" fields "${case}")
      list(GET fields 0 name)
      list(GET fields 1 args)
      list(GET fields 2 regex)
      string(REPLACE "," ";" args "${args}")
      add_test(NAME ${prefix}_${name}
        COMMAND ${CMAKE_COMMAND} -DPROGRAM=$<TARGET_FILE:${target}> -DOUT=${CMAKE_CURRENT_BINARY_DIR}/test_${prefix}_${name}
                "-DARGS=${args}" "-DREGEX=${regex}" -P ${CMAKE_CURRENT_SOURCE_DIR}/expect_failure.cmake)
    endforeach()
  endfunction()
  add_test(NAME example_coronagraph_images
    COMMAND ${CMAKE_COMMAND} -DPROGRAM=$<TARGET_FILE:coronagraph_images> -DOUT=${CMAKE_CURRENT_BINARY_DIR}/test_coronagraph_images
            "-DARGS=--pupil-pixels;96"
            "-DEXPECT=internal/pupil.png;internal/apodizer.fits;internal/lyot_stop.png;internal/off_axis_psf.fits;internal/coronagraph_aberrated.png;vlt/coronagraph_unaberrated.fits;vlt/pupil.png"
            -P ${CMAKE_CURRENT_SOURCE_DIR}/check_outputs.cmake)
  # The bench built in user code: a vortex, then the example's own sampled-mask policy, through the same loop.
  add_test(NAME example_custom_bench
    COMMAND ${CMAKE_COMMAND} -DPROGRAM=$<TARGET_FILE:custom_bench> -DOUT=${CMAKE_CURRENT_BINARY_DIR}/test_custom_bench
            "-DARGS=--pupil-pixels;64;--iterations;2"
            "-DEXPECT=summary.json;initial_image.png;final_image.fits;images.fits;dm_surface.png;contrast_curves.csv;contrast_curves.png"
            -DCHECKER=$<TARGET_FILE:fits_tool> -DDEEPER_BY=80  # measured 234
            -P ${CMAKE_CURRENT_SOURCE_DIR}/check_outputs.cmake)
  add_test(NAME example_custom_bench_own_policy
    COMMAND ${CMAKE_COMMAND} -DPROGRAM=$<TARGET_FILE:custom_bench> -DOUT=${CMAKE_CURRENT_BINARY_DIR}/test_custom_bench_own_policy
            "-DARGS=--pupil-pixels;64;--iterations;2;--coronagraph;custom"
            "-DEXPECT=summary.json;custom_mask.fits;final_image.png"
            -DCHECKER=$<TARGET_FILE:fits_tool> -DDEEPER_BY=10  # measured 40
            -P ${CMAKE_CURRENT_SOURCE_DIR}/check_outputs.cmake)
  add_refusal_tests(custom_bench example_custom_bench_refuses
    "charge_without_vortex|--coronagraph,fqpm,--charge,4|--charge: expected only with --coronagraph vortex"
    "charge_zero|--charge,0|VortexMask charge: expected a non-zero topological charge"
    "mask_not_fits|--coronagraph,custom,--custom-mask,${CMAKE_CURRENT_SOURCE_DIR}/CMakeLists.txt|CMakeLists.txt: expected a valid FITS file")
  # `darkhole run` on a shipped configuration at reduced size, checked by check_outputs.cmake: the test's name, the
  # configuration, the files it must write, the factor it must dig by, then its overrides (section.key=value each).
  function(add_run_test name config expect deeper_by)
    set(sets)
    foreach(assignment IN LISTS ARGN)
      list(APPEND sets --set ${assignment})
    endforeach()
    add_test(NAME darkhole_run_${name}
      COMMAND ${CMAKE_COMMAND} -DPROGRAM=$<TARGET_FILE:darkhole_program> -DOUT=${CMAKE_CURRENT_BINARY_DIR}/test_darkhole_${name}
              "-DARGS=run;${CMAKE_CURRENT_SOURCE_DIR}/configs/${config}.toml;--no-cache;${sets}" "-DEXPECT=${expect}"
              -DCHECKER=$<TARGET_FILE:fits_tool> -DDEEPER_BY=${deeper_by} -P ${CMAKE_CURRENT_SOURCE_DIR}/check_outputs.cmake)
  endfunction()
  set(loop_outputs "summary.json;initial_image.png;final_image.fits;images.fits;dm_surface.png;invertibility.fits;contrast_curves.csv;contrast_curves.png")
  # The paper's experiment (measured 2.8 on 2026-12-21), and over a 10 % band with broadband probing: one camera, the
  # probe model summed over two sub-bands (measured 2.7 at 64 pupil pixels).
  add_run_test(sphere_paper sphere_paper "${loop_outputs}" 2 optics.pupil_pixels=96 control.iterations=1)
  add_run_test(sphere_paper_broadband sphere_paper "${loop_outputs}" 1.6 optics.pupil_pixels=64 control.iterations=1
               optics.bandwidth_fraction=0.1 control.subbands=2 optics.wavelengths=5 "estimator.mode='broadband'")
  # The 10 % band preset, calibrated: two sub-band cameras of 2 wavelengths, one set of maps fitted through every
  # wavelength of each (sub_band_model), corrections on the model between images, the band-sampling check (measured 6.1).
  add_run_test(sphere_band_10_calibrated sphere_band_10_calibrated
               "summary.json;calibrated_phase_nm.fits;calibrated_log_amplitude.fits;final_image_subbands.fits;final_image_subband_2.png;contrast_curves_subbands.png"
               3 optics.pupil_pixels=64 detector.pixels=64 control.iterations=2 control.subbands=2 optics.wavelengths=4
               calibration.iterations=5 calibration.exposures=16 "calibration.sub_band_model='wavelengths'" control.model_iterations=2)
  # The large preset (two DMs, a charge-6 vortex, a 10 % band, adjoint EFC) at a twentieth of its actuators, 3 sub-bands,
  # one iteration (measured 5.4).
  add_run_test(large_two_dm_vortex large_two_dm_vortex "summary.json;dm2_surface.png;final_image_subbands.fits" 3 optics.pupil_pixels=64
               dm[1].actuators_across=24 dm[1].pitch=0.0454545 dm[2].actuators_across=24 dm[2].pitch=0.0454545 dark_hole.outer_lambda_d=10
               detector.pixels=56 probes.ring_radius=5 control.iterations=1 control.subbands=3 optics.wavelengths=3)
  # The deep preset with a controller that knows the true aberrations (`jacobian_model = "truth"`, a diagnostic; measured 37.8).
  add_run_test(sphere_deep_truth sphere_deep "summary.json;final_image.fits" 10 optics.pupil_pixels=64 control.iterations=2
               "control.jacobian_model='truth'")
  # The must-show of the file exchange at reduced sampling: `darkhole run` against the simulator example, whose detector is
  # shifted and turned without telling it; centring must find the placement and the loop must dig.
  add_test(NAME example_file_bench_simulator_through_files
    COMMAND ${CMAKE_COMMAND} -DSIMULATOR=$<TARGET_FILE:file_bench_simulator> -DPROGRAM=$<TARGET_FILE:darkhole_program>
            -DCONFIG=${CMAKE_CURRENT_SOURCE_DIR}/configs/sphere_file_bench.toml
            -DWORK=${CMAKE_CURRENT_BINARY_DIR}/test_file_bench_simulator_through_files -DOFFSET_X=0.3 -DOFFSET_Y=-0.2 -DROTATION=0.5
            "-DSIMULATOR_ARGS=--pupil-pixels;96;--remove-tip-tilt;--timeout;300"
            "-DARGS=--set;optics.pupil_pixels=96;--set;control.iterations=2;--set;instrument.timeout_s=300;--set;calibration.enabled=false;--no-cache"
            -P ${CMAKE_CURRENT_SOURCE_DIR}/file_bench_simulator/run_pair.cmake)
  add_test(NAME example_sphere_on_sky
    COMMAND ${CMAKE_COMMAND} -DPROGRAM=$<TARGET_FILE:sphere_on_sky> -DOUT=${CMAKE_CURRENT_BINARY_DIR}/test_sphere_on_sky
            "-DARGS=--pupil-pixels;96;--iterations;1;--screens;4"
            "-DEXPECT=summary.json;contrast_curves.csv;contrast_curves.png;saxo_uncorrected.fits;saxo_corrected.png;saxo_plus_uncorrected.png;saxo_plus_corrected.fits"
            -DCHECKER=$<TARGET_FILE:fits_tool> -DDEEPER_BY=6  # measured 10.1 (the internal-source correction)
            "-DINITIAL_KEY=correction;mean_before" "-DFINAL_KEY=correction;mean_after"
            -P ${CMAKE_CURRENT_SOURCE_DIR}/check_outputs.cmake)
  add_refusal_tests(sphere_on_sky example_sphere_on_sky_refuses
    "vortex|--config,${CMAKE_CURRENT_SOURCE_DIR}/configs/lab_vortex_half.toml|--config .*lab_vortex_half.toml: expected a simulated experiment in one wavelength with one DM and the APLC"
    "unknown_key|--set,control.gian=0.5|control.gian: expected one of the keys")
  add_executable(fits_tool darkhole/tests/fits_tool.cpp)
  target_link_libraries(fits_tool PRIVATE darkhole::io)
  # config|DEEPER_BY|FIRST_RUN_ONLY in 2 iterations (measured 12.4, 5.5, 12.6). The cache and the probes subcommand are
  # one code path for every Lyot configuration: tested on the main job's.
  foreach(case sphere_internal_half|8|OFF sphere_internal_full|3.5|ON sphere_vlt_half|8|ON)
    string(REPLACE "|" ";" fields "${case}")
    list(GET fields 0 config)
    list(GET fields 1 deeper_by)
    list(GET fields 2 first_run_only)
    add_test(NAME darkhole_run_${config}
      COMMAND ${CMAKE_COMMAND} -DPROGRAM=$<TARGET_FILE:darkhole_program> -DFITS_TOOL=$<TARGET_FILE:fits_tool>
              -DCONFIG=${CMAKE_CURRENT_SOURCE_DIR}/configs/${config}.toml -DWORK=${CMAKE_CURRENT_BINARY_DIR}/test_darkhole_${config}
              -DDEEPER_BY=${deeper_by} -DFIRST_RUN_ONLY=${first_run_only}
              -P ${CMAKE_CURRENT_SOURCE_DIR}/darkhole/tests/run_config.cmake)
  endforeach()
  # The vortex bench: one run on a 64-pixel pupil (the cache and the probes subcommand are the Lyot configurations' to
  # test; at 96 pixels the run took 52 s under the sanitizers, mostly the general-path Jacobian).
  add_test(NAME darkhole_run_lab_vortex_half
    COMMAND ${CMAKE_COMMAND} -DPROGRAM=$<TARGET_FILE:darkhole_program> -DFITS_TOOL=$<TARGET_FILE:fits_tool>
            -DCONFIG=${CMAKE_CURRENT_SOURCE_DIR}/configs/lab_vortex_half.toml -DWORK=${CMAKE_CURRENT_BINARY_DIR}/test_darkhole_lab_vortex_half
            "-DEXTRA=--set;optics.pupil_pixels=64" -DDEEPER_BY=50 -DFIRST_RUN_ONLY=ON  # measured 159
            -P ${CMAKE_CURRENT_SOURCE_DIR}/darkhole/tests/run_config.cmake)
  # A bench session through files: `darkhole simulate-bench` and `darkhole run` side by side give the records of the same
  # experiment in process through a command map (without one: the capability matrix's files cells, MODE=same); a bench
  # that goes away after 8 images stops the run cleanly, its checkpoint kept, and a new bench with --resume finishes it;
  # a detector shifted and turned is found by centring (in the run, or by darkhole centre before it); a bench in counts
  # is calibrated with its frames. The centring in the run is the two-DM bench's (both DMs registered, DM 2 out of the
  # pupil, each command carrying both DMs' ranges). Over a band (band_centre) each sub-band camera's spots are measured,
  # and every sub-band's model is registered and calibrated; band_counts calibrates each sub-band camera's counts.
  foreach(mode map timeout resume centre placement counts band_centre band_counts)
    set(config sphere_file_bench)
    if(mode STREQUAL "centre")
      set(config sphere_file_bench_two_dms)
    elseif(mode MATCHES "^band_")
      set(config sphere_file_bench_band)
    endif()
    add_test(NAME darkhole_bench_session_${mode}
      COMMAND ${CMAKE_COMMAND} -DPROGRAM=$<TARGET_FILE:darkhole_program> -DFITS_TOOL=$<TARGET_FILE:fits_tool>
              -DCONFIG=${CMAKE_CURRENT_SOURCE_DIR}/configs/${config}.toml
              -DWORK=${CMAKE_CURRENT_BINARY_DIR}/test_darkhole_bench_session_${mode} -DMODE=${mode} -DIMAGES=8
              -P ${CMAKE_CURRENT_SOURCE_DIR}/darkhole/tests/run_bench_pair.cmake)
  endforeach()
  # A bench that misbehaves, each case of `simulate-bench --fault` once, against a clean session: a wrong size, a
  # stale image, an old number and a late image stop the run by name and a resume gives the clean records; NaN and
  # saturated pixels are left out and counted; a bench that restarts mid-run changes nothing.
  add_test(NAME darkhole_bench_faults
    COMMAND ${CMAKE_COMMAND} -DPROGRAM=$<TARGET_FILE:darkhole_program> -DFITS_TOOL=$<TARGET_FILE:fits_tool>
            -DCONFIG=${CMAKE_CURRENT_SOURCE_DIR}/configs/sphere_file_bench.toml -DWORK=${CMAKE_CURRENT_BINARY_DIR}/test_darkhole_bench_faults
            -P ${CMAKE_CURRENT_SOURCE_DIR}/darkhole/tests/fault_table.cmake)
  # Two DMs, the second 0.6 m out of the pupil ([[dm]] tables): both surfaces are written. One run: the cache and
  # the probes subcommand are the one-DM configurations' to test, and each run's 2748-actuator decomposition costs
  # about 20 s under the sanitizers.
  add_test(NAME darkhole_run_sphere_internal_full_two_dms
    COMMAND ${CMAKE_COMMAND} -DPROGRAM=$<TARGET_FILE:darkhole_program> -DFITS_TOOL=$<TARGET_FILE:fits_tool>
            -DCONFIG=${CMAKE_CURRENT_SOURCE_DIR}/configs/sphere_internal_full_two_dms.toml -DWORK=${CMAKE_CURRENT_BINARY_DIR}/test_darkhole_two_dms
            "-DEXTRA=--set;optics.pupil_pixels=64" "-DEXPECT_EXTRA=dm2_surface.png;dm2_surfaces.fits" -DDEEPER_BY=7 -DFIRST_RUN_ONLY=ON  # measured 17.2 at 64 px
            -P ${CMAKE_CURRENT_SOURCE_DIR}/darkhole/tests/run_config.cmake)
  # Over a 10 % band: two sub-bands, a camera each, the sub-bands' Jacobians stacked (and cached under their own key),
  # and the configuration's calibration fitting both cameras' images.
  add_test(NAME darkhole_run_band
    COMMAND ${CMAKE_COMMAND} -DPROGRAM=$<TARGET_FILE:darkhole_program> -DFITS_TOOL=$<TARGET_FILE:fits_tool>
            -DCONFIG=${CMAKE_CURRENT_SOURCE_DIR}/configs/sphere_internal_half.toml -DWORK=${CMAKE_CURRENT_BINARY_DIR}/test_darkhole_band
            "-DEXTRA=--set;optics.bandwidth_nm=167;--set;control.subbands=2;--set;optics.pupil_pixels=64"
            -DDEEPER_BY=5  # measured 13.6 at 64 px
            -P ${CMAKE_CURRENT_SOURCE_DIR}/darkhole/tests/run_config.cmake)
  # The capability matrix: {1, 2 DMs} x {one wavelength, a 10 % band} x {APLC, vortex} x {calibration off, on} x {in process,
  # behind files with `darkhole simulate-bench`}, each cell 2 iterations of `darkhole run` on the matrix's small bench
  # (matrix_bench.toml), which must dig 2x (measured 29-41x, Release, 2026-12-21). A cell behind files must also give its
  # in-process twin's records (1e-9), and runs after it; over the band each of its images is a cube of the sub-band
  # cameras' images.
  # The cells share one Jacobian cache (a twin behind files and the Python matrix reuse the Jacobian its cell
  # computed), emptied before the cells run so that a rebuilt program never reads a Jacobian of the last build.
  add_test(NAME darkhole_matrix_cache COMMAND ${CMAKE_COMMAND} -E rm -rf ${CMAKE_CURRENT_BINARY_DIR}/matrix_jacobian_cache)
  set_tests_properties(darkhole_matrix_cache PROPERTIES FIXTURES_SETUP matrix_cache)
  foreach(dms 1 2)
    foreach(light mono band)
      foreach(fpm aplc vortex)
        foreach(calibration off on)
          foreach(instrument simulated files)
            set(cell ${dms}dm_${light}_${fpm}_calibration_${calibration}_${instrument})
            set(twin ${dms}dm_${light}_${fpm}_calibration_${calibration}_simulated)
            set(extra -DDEEPER_BY=2)
            if(instrument STREQUAL "files")
              list(APPEND extra -DTWIN=${CMAKE_CURRENT_BINARY_DIR}/test_darkhole_matrix_${twin})
            endif()
            add_test(NAME darkhole_matrix_${cell}
              COMMAND ${CMAKE_COMMAND} -DPROGRAM=$<TARGET_FILE:darkhole_program> -DFITS_TOOL=$<TARGET_FILE:fits_tool>
                      -DCONFIG=${CMAKE_CURRENT_SOURCE_DIR}/darkhole/tests/matrix_bench.toml -DWORK=${CMAKE_CURRENT_BINARY_DIR}/test_darkhole_matrix_${cell}
                      "-DCELL=${dms};${light};${fpm};${calibration};${instrument}" ${extra}
                      -P ${CMAKE_CURRENT_SOURCE_DIR}/darkhole/tests/capability_matrix.cmake)
            # early in the run (a fresh clone has no timings to order by), so that the Python matrix does not wait at the end
            set_tests_properties(darkhole_matrix_${cell} PROPERTIES COST 9000 FIXTURES_REQUIRED matrix_cache)
            # every cell sets up python_matrix's fixture (python/CMakeLists.txt), which runs them again from Python
            if(instrument STREQUAL "simulated")
              set_tests_properties(darkhole_matrix_${cell} PROPERTIES FIXTURES_SETUP "darkhole_matrix;matrix_${twin}")
            else()
              set_tests_properties(darkhole_matrix_${cell} PROPERTIES FIXTURES_SETUP darkhole_matrix FIXTURES_REQUIRED "matrix_cache;matrix_${twin}")
            endif()
          endforeach()
        endforeach()
      endforeach()
    endforeach()
  endforeach()
  # SIGKILL three times, --resume each time: the same records as a run that never stopped (noise, a step limit,
  # re-linearisation, steps through the (calibrated) model, a saturation level and a calibration after every iteration
  # on, so that every piece of state the checkpoint keeps matters; the calibrations, 5 L-BFGS iterations on 8 images each, also make every iteration long
  # enough to be killed in its middle: about 5 s under the sanitizers on a 64-pixel pupil).
  add_executable(kill_and_resume darkhole/tests/kill_and_resume.cpp)
  target_link_libraries(kill_and_resume PRIVATE darkhole::io)
  add_test(NAME darkhole_kill_and_resume
    COMMAND kill_and_resume $<TARGET_FILE:darkhole_program> ${CMAKE_CURRENT_SOURCE_DIR}/configs/sphere_internal_half.toml
            ${CMAKE_CURRENT_BINARY_DIR}/test_darkhole_kill_and_resume
            --set optics.pupil_pixels=64 --set detector.pixels=64 --set control.iterations=4 --set control.modes=300
            --set control.relinearize_every=3 --set control.model_steps=3 --set control.model_iterations=2 --set control.step_limit_nm=5 --set estimator.saturation=1e-2
            --set noise.photons_per_second=1e10 --set noise.read_noise_e=2 --set calibration.iterations=5
            --set calibration.every=1 --set calibration.exposures=8)
  # Through files: the bench session on its simulated bench (centring on its shifted, turned detector first), the run
  # SIGKILLed 10 times at random moments and resumed each time, the bench living through it: the uninterrupted run's
  # records, placement and images. A 21 x 21 DM: every start decomposes the Jacobian again.
  add_test(NAME darkhole_kill_and_resume_bench
    COMMAND kill_and_resume $<TARGET_FILE:darkhole_program> ${CMAKE_CURRENT_SOURCE_DIR}/configs/sphere_file_bench.toml
            ${CMAKE_CURRENT_BINARY_DIR}/test_darkhole_kill_and_resume_bench --bench 10
            --set optics.pupil_pixels=64 --set detector.pixels=64 --set control.iterations=12 --set control.modes=200
            --set dm.actuators_across=21 --set dm.pitch=0.05 "--set" "dm.dead_actuators=[]" --set calibration.enabled=false)
  # The longest test under the sanitizers (in the suite on 2026-12-21: 142 s with 4 iterations, 161 s with 5): CTest
  # starts it first, so that it does not run alone at the end of a clean CI run, which has no timings of earlier runs
  # to order the tests by.
  set_tests_properties(darkhole_kill_and_resume PROPERTIES COST 10000)
  # Random bytes, mutated shipped configurations and random --set overrides: read and built, or darkhole::Error.
  add_executable(fuzz_config darkhole/tests/fuzz_config.cpp)
  target_link_libraries(fuzz_config PRIVATE darkhole::experiment)
  add_test(NAME darkhole_fuzz_config
    COMMAND fuzz_config ${CMAKE_CURRENT_SOURCE_DIR}/configs/sphere_vlt_half.toml ${CMAKE_CURRENT_BINARY_DIR}/test_darkhole_fuzz_config 600 120)
  add_test(NAME darkhole_calibration_fits_truth
    COMMAND ${CMAKE_COMMAND} -DPROGRAM=$<TARGET_FILE:darkhole_program> -DFITS_TOOL=$<TARGET_FILE:fits_tool>
            -DCONFIG=${CMAKE_CURRENT_SOURCE_DIR}/configs/sphere_internal_half.toml -DWORK=${CMAKE_CURRENT_BINARY_DIR}/test_darkhole_calibration_fits_truth
            -P ${CMAKE_CURRENT_SOURCE_DIR}/darkhole/tests/calibration_fits_truth.cmake)
  add_test(NAME darkhole_config_keys_page
    COMMAND ${CMAKE_COMMAND} -DPROGRAM=$<TARGET_FILE:darkhole_program> -DPAGE=${PROJECT_SOURCE_DIR}/docs/configuration.md
            -DWORK=${CMAKE_CURRENT_BINARY_DIR} -P ${CMAKE_CURRENT_SOURCE_DIR}/darkhole/tests/config_keys_page.cmake)
  add_test(NAME darkhole_broken_configs
    COMMAND ${CMAKE_COMMAND} -DPROGRAM=$<TARGET_FILE:darkhole_program> -DFITS_TOOL=$<TARGET_FILE:fits_tool>
            -DWORK=${CMAKE_CURRENT_BINARY_DIR}/test_darkhole_broken -P ${CMAKE_CURRENT_SOURCE_DIR}/darkhole/tests/broken_configs.cmake)
  # The longest tests start first on a fresh clone (no cost data yet), so that neither core idles at the end: each of
  # these took 35 to 97 s under the sanitizers (2026-12-18).
  set_tests_properties(darkhole_calibration_fits_truth darkhole_run_sphere_band_10_calibrated
                       darkhole_broken_configs darkhole_run_sphere_internal_full darkhole_run_sphere_internal_full_two_dms
                       darkhole_run_band darkhole_run_sphere_paper_broadband example_file_bench_simulator_through_files
                       darkhole_run_sphere_internal_half darkhole_run_sphere_vlt_half darkhole_run_lab_vortex_half darkhole_run_large_two_dm_vortex
                       darkhole_bench_session_placement  # 57 s since it calibrates, and the last test to end on 2026-12-21
                       darkhole_bench_session_band_centre darkhole_bench_session_band_counts  # 163 s and 59 s, the last to end on 2026-12-25
                       PROPERTIES COST 5000)
endif()
