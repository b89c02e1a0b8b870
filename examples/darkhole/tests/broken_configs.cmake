# Feeds `darkhole` broken configurations: each must fail with a non-zero exit and a message naming the file,
# the key and what was expected, and leave no output folder behind. Inputs: PROGRAM, FITS_TOOL, WORK.
file(REMOVE_RECURSE ${WORK})
file(MAKE_DIRECTORY ${WORK})
execute_process(COMMAND ${FITS_TOOL} write ${WORK}/small_pupil.fits 10 10 RESULT_VARIABLE rc)
execute_process(COMMAND ${FITS_TOOL} junk ${WORK}/junk.fits)
execute_process(COMMAND ${FITS_TOOL} write ${WORK}/frame128.fits 128 128 RESULT_VARIABLE rc)
set(count 0)

function(expect_failure name content regex)
  set(config ${WORK}/${name}.toml)
  set(out ${WORK}/out_${name})
  file(WRITE ${config} "${content}")
  # 64 pupil pixels unless the case is about them: the loader builds the pupil and designs the apodizer before it
  # reads the later sections, which at the default 256 pixels took 0.85 s a call under the sanitizers (0.15 s at 64)
  set(small)
  if(NOT content MATCHES "pupil_pixels")
    set(small --set optics.pupil_pixels=64)
  endif()
  foreach(command run jacobian probes)
    execute_process(COMMAND ${PROGRAM} ${command} ${config} --out ${out} --cache-dir ${WORK}/cache ${small}
                    RESULT_VARIABLE rc OUTPUT_VARIABLE stdout ERROR_VARIABLE stderr)
    if(NOT rc EQUAL 1)  # 1: a clean error; anything else is a crash (or a sanitizer report)
      message(FATAL_ERROR "${name}: darkhole ${command} exited with ${rc}, not 1 (a clean error):\n${stdout}\n${stderr}")
    endif()
    if(NOT stderr MATCHES "${regex}")
      message(FATAL_ERROR "${name}: darkhole ${command} said\n${stderr}\nexpected a message matching: ${regex}")
    endif()
    if(EXISTS ${out} OR EXISTS ${WORK}/cache)
      message(FATAL_ERROR "${name}: darkhole ${command} left output behind")
    endif()
  endforeach()
  message(STATUS "${name}: ${stderr}")
endfunction()

expect_failure(unknown_key "[optics]\nwavelenght_nm = 1600\n"
               "unknown_key.toml:2: optics.wavelenght_nm: expected one of the keys wavelength_nm")
expect_failure(unknown_section "[optic]\nwavelength_nm = 1600\n"
               "unknown_section.toml:1: optic: expected one of the sections")
expect_failure(wrong_type "[control]\niterations = \"ten\"\n"
               "wrong_type.toml:2: control.iterations: expected a non-negative iteration count, got a string")
expect_failure(wrong_type_bool "[estimator]\nfollow_dm = 1\n"
               "wrong_type_bool.toml:2: estimator.follow_dm: expected true or false, got an integer")
expect_failure(negative_wavelength "[optics]\nwavelength_nm = -1667\n"
               "negative_wavelength.toml:2: optics.wavelength_nm: expected a positive wavelength in nm, got -1667")
expect_failure(bad_choice "[dark_hole]\nshape = \"round\"\n"
               "bad_choice.toml:2: dark_hole.shape: expected one of half, full, annulus, got \"round\"")
# two DMs: the second out of the pupil needs the beam's diameter; probes on a DM that is not there; no calibration
expect_failure(dm_without_beam "[[dm]]\n[[dm]]\ndistance_m = 0.3\n"
               "optics.beam_diameter_m: expected a positive beam diameter on the DMs in m")
expect_failure(probe_dm_missing "[probes]\ndm = 2\n"
               "probe_dm_missing.toml:2: probes.dm: expected the number of a DM of \\[\\[dm\\]\\] \\(from 1\\), got 2")
expect_failure(dm_unknown_key "[[dm]]\n[[dm]]\ndistanse_m = 0.3\n"
               "dm_unknown_key.toml:3: dm\\[2\\].distanse_m: expected one of the keys")
expect_failure(missing_fits "[pupil]\nkind = \"fits\"\nfile = \"nowhere.fits\"\n"
               "missing_fits.toml:3: pupil.file: expected an existing file, got .*nowhere.fits")
expect_failure(fits_needed "[apodizer]\nkind = \"fits\"\n"
               "fits_needed.toml: apodizer.file: expected a FITS file name \\(apodizer kind = \"fits\"\\)")
expect_failure(wrong_size_fits "[optics]\npupil_pixels = 96\n[pupil]\nkind = \"fits\"\nfile = \"small_pupil.fits\"\n"
               "small_pupil.fits: expected an image of 96x96 pixels, got 10x10")
expect_failure(junk_fits "[pupil]\nkind = \"fits\"\nfile = \"junk.fits\"\n" "junk.fits")
expect_failure(dead_off_grid "[dm]\ndead_actuators = [[3, 41]]\n"
               "dead_off_grid.toml:2: dm.dead_actuators: expected \\[row, column\\] pairs on the actuator grid, got \\[3, 41\\]")
expect_failure(not_toml "[optics\nwavelength_nm = 1600\n" "not_toml.toml:1: expected valid TOML")
expect_failure(schedule_needs_tikhonov "[control]\nschedule = \"relax_and_bump\"\n"
               "control.schedule: expected \"fixed\" unless regularization = \"tikhonov\"")
expect_failure(calibration_after_zero "[calibration]\nenabled = true\nafter = 0\n"
               "calibration_after_zero.toml:3: calibration.after: expected an iteration in \\[1, 100000\\], got 0")
expect_failure(calibration_bad_basis "[calibration]\nbasis = \"zernike\"\n"
               "calibration_bad_basis.toml:2: calibration.basis: expected one of fine, dm, pixels, got \"zernike\"")
expect_failure(calibration_negative_prior "[calibration]\nphase_prior_nm = -10\n"
               "calibration_negative_prior.toml:2: calibration.phase_prior_nm: expected a prior rms in \\[0.001, 1e6\\] nm, got -10")
expect_failure(calibration_enabled_type "[calibration]\nenabled = \"yes\"\n"
               "calibration_enabled_type.toml:2: calibration.enabled: expected true or false, got a string")
expect_failure(adaptive_scale "[probes]\nadaptive = true\nadaptive_min_scale = 1.5\n"
               "adaptive_scale.toml:3: probes.adaptive_min_scale: expected a fraction of the probe height in \\(0, 1\\], got 1.5")
expect_failure(adaptive_broadband "[optics]\nbandwidth_nm = 54\n[estimator]\nmode = \"broadband\"\n[probes]\nadaptive = true\n"
               "adaptive_broadband.toml:6: probes.adaptive: expected false with \\[estimator\\] mode = \"broadband\"")
expect_failure(band_with_calibration "[optics]\nbandwidth_nm = 54\n[estimator]\nmode = \"broadband\"\n[calibration]\nenabled = true\n"
               "band_with_calibration.toml:6: calibration.enabled: expected false with \\[estimator\\] mode = \"broadband\"")
expect_failure(charge_with_disk "[fpm]\nkind = \"opaque_disk\"\ncharge = 2\n"
               "charge_with_disk.toml:3: fpm.charge: expected a charge only with kind = \"vortex\", got kind = \"opaque_disk\"")
expect_failure(radius_with_vortex "[apodizer]\nkind = \"none\"\n[fpm]\nkind = \"vortex\"\nradius_lambda_d = 2\n"
               "radius_with_vortex.toml:5: fpm.radius_lambda_d: expected this key only with kind = \"opaque_disk\"")
expect_failure(aplc_with_vortex "[apodizer]\nkind = \"aplc\"\n[fpm]\nkind = \"vortex\"\n"
               "aplc_with_vortex.toml:2: apodizer.kind: expected \"none\" or \"fits\" with a phase mask")
expect_failure(zero_charge "[fpm]\nkind = \"vortex\"\ncharge = 0\n"
               "zero_charge.toml:3: fpm.charge: expected a non-zero topological charge")
expect_failure(files_with_aberrations "[instrument]\nkind = \"files\"\noutbox = \"a\"\ninbox = \"b\"\n[aberrations]\nphase_rms_nm = 10\n"
               "files_with_aberrations.toml:5: aberrations: expected no \\[aberrations\\] with \\[instrument\\] kind = \"files\" \\(it describes a simulation's truth")
expect_failure(files_without_outbox "[instrument]\nkind = \"files\"\ninbox = \"b\"\n"
               "files_without_outbox.toml: instrument.outbox: expected the folder the commands are written to")
expect_failure(simulated_bench_in_process "[simulated_bench]\noffset_x_px = 0.3\n"
               "simulated_bench_in_process.toml:1: simulated_bench: expected \\[simulated_bench\\] only with \\[instrument\\] kind = \"files\"")
expect_failure(bench_drift_negative "[instrument]\nkind = \"files\"\noutbox = \"a\"\ninbox = \"b\"\n[simulated_bench]\ndrift_wavefront_nm = -1\n"
               "bench_drift_negative.toml:6: simulated_bench.drift_wavefront_nm: expected a drift of 0 to 100 nm rms of the entrance wavefront")
expect_failure(maintenance_broadband "[optics]\nbandwidth_nm = 167\n[estimator]\nmode = \"broadband\"\n[maintenance]\nenabled = true\n"
               "maintenance_broadband.toml:6: maintenance.enabled: expected false with \\[estimator\\] mode = \"broadband\"")
expect_failure(files_over_band_frames "[optics]\nbandwidth_nm = 54\n[estimator]\nmode = \"broadband\"\n[instrument]\nkind = \"files\"\noutbox = \"a\"\ninbox = \"b\"\n[calibration_frames]\nbackground_file = \"x.fits\"\n"
               "files_over_band_frames.toml:9: calibration_frames: expected \\[calibration_frames\\] over a band with a camera per sub-band")
expect_failure(command_map_in_process "[command_map]\nfile = \"map.fits\"\n"
               "command_map_in_process.toml:1: command_map: expected \\[command_map\\] only with \\[instrument\\] kind = \"files\"")
expect_failure(command_map_wrong_size "[instrument]\nkind = \"files\"\noutbox = \"a\"\ninbox = \"b\"\n[command_map]\nfile = \"small_pupil.fits\"\n"
               "small_pupil.fits: expected a matrix with one column per actuator \\(NAXIS1 = 1681\\)")
expect_failure(centring_both "[centring]\nbefore_loop = true\nplacement_file = \"small_pupil.fits\"\n"
               "centring_both.toml:3: centring.placement_file: expected either a placement file or before_loop = true, not both")
expect_failure(centring_one_pattern "[centring]\nbefore_loop = true\npatterns = [[10, 10, 0]]\n"
               "centring_one_pattern.toml:3: centring.patterns: expected at least 2 patterns \\(their scatter is the measurement's uncertainty\\)")
expect_failure(centring_spots_off_detector "[centring]\nbefore_loop = true\npatterns = [[19, 10, 0], [10, 10, 90]]\n"
               "centring_spots_off_detector.toml:3: centring.patterns: expected \\[cycles per pupil, amplitude nm, angle degrees\\] rows: 0 < cycles < 16.7")
expect_failure(centring_over_band_broadband "[optics]\nbandwidth_nm = 54\n[estimator]\nmode = \"broadband\"\n[centring]\nbefore_loop = true\n"
               "centring_over_band_broadband.toml:6: centring.before_loop: expected no centring with \\[estimator\\] mode = \"broadband\"")
expect_failure(centring_over_band_wavelengths "[optics]\nbandwidth_nm = 54\n[calibration]\nenabled = true\nsub_band_model = \"wavelengths\"\n[centring]\nbefore_loop = true\n"
               "centring_over_band_wavelengths.toml:5: calibration.sub_band_model: expected \"centre\" with \\[centring\\]")
expect_failure(centring_junk_placement "[centring]\nplacement_file = \"junk.fits\"\n"
               "junk.fits: expected a JSON placement")
expect_failure(frames_in_process "[calibration_frames]\nbackground_file = \"small_pupil.fits\"\n"
               "frames_in_process.toml:1: calibration_frames: expected \\[calibration_frames\\] only with \\[instrument\\] kind = \"files\"")
expect_failure(frames_wrong_size "[instrument]\nkind = \"files\"\noutbox = \"a\"\ninbox = \"b\"\n[calibration_frames]\nbackground_file = \"small_pupil.fits\"\n"
               "small_pupil.fits: expected one 128 x 128 frame on the \\[detector\\] grid")
expect_failure(frames_without_psf "[instrument]\nkind = \"files\"\noutbox = \"a\"\ninbox = \"b\"\n[calibration_frames]\nbackground_file = \"frame128.fits\"\n"
               "calibration_frames.psf_file: expected a FITS file name \\(a frame on the \\[detector\\] grid\\)")
expect_failure(frames_without_exposure "[instrument]\nkind = \"files\"\noutbox = \"a\"\ninbox = \"b\"\n[calibration_frames]\nbackground_file = \"frame128.fits\"\npsf_file = \"frame128.fits\"\nnd_transmission = 0.001\npsf_exposure_s = 0.01\n"
               "calibration_frames.exposure_s: expected the exposure in s of every image the bench sends")
expect_failure(spatial_weight_radii "[control]\nspatial_weights = [[0.0, 4.0, 3.0], [4.0, 3.0, 2.0]]\n"
               "spatial_weight_radii.toml:2: control.spatial_weights: expected \\[inner λ/D, outer λ/D, weight\\] rows with 0 <= inner < outer and a positive weight, got \\[4, 3, 2\\]")
expect_failure(spatial_weight_row "[control]\nspatial_weights = [[0.0, 4.0]]\n"
               "spatial_weight_row.toml:2: control.spatial_weights: expected .*, got an entry that is not 3 numbers")
expect_failure(model_iterations_many "[control]\nmodel_iterations = 21\n"
               "model_iterations_many.toml:2: control.model_iterations: expected 1 to 20 corrections on the model per image \\(1: one per image\\), got 21")
expect_failure(model_steps_zero "[control]\nmodel_steps = 0\n"
               "model_steps_zero.toml:2: control.model_steps: expected 1 to 20 steps through the model per correction \\(1: the linear EFC step\\), got 0")
expect_failure(subbands_without_band "[control]\nsubbands = 3\n"
               "subbands_without_band.toml:2: control.subbands: expected 1 to 100 sub-bands \\(more than 1 only with \\[optics\\] bandwidth_nm above 0\\), got 3")
expect_failure(too_few_wavelengths "[optics]\nbandwidth_nm = 100\nwavelengths = 2\n[control]\nsubbands = 3\n"
               "too_few_wavelengths.toml:3: optics.wavelengths: expected at least one simulated wavelength per sub-band")
expect_failure(broadband_mono "[estimator]\nmode = \"broadband\"\n"
               "broadband_mono.toml:2: estimator.mode: expected \"per_subband\" unless \\[optics\\] bandwidth_nm is above 0")
expect_failure(band_too_wide "[optics]\nbandwidth_nm = 2000\n"
               "band_too_wide.toml:2: optics.bandwidth_nm: expected a band width in nm from 0")
expect_failure(band_twice "[optics]\nbandwidth_nm = 100\nbandwidth_fraction = 0.1\n"
               "band_twice.toml:3: optics.bandwidth_fraction: expected either bandwidth_nm or bandwidth_fraction, not both, got both")
expect_failure(band_fraction_too_wide "[optics]\nbandwidth_fraction = 0.6\n"
               "band_fraction_too_wide.toml:2: optics.bandwidth_fraction: expected a band width from 0 \\(monochromatic\\) to 0.5 of the wavelength, got 0.6")
expect_failure(sampling_check_mono "[optics]\nsampling_check = true\n"
               "sampling_check_mono.toml:2: optics.sampling_check: expected false in monochromatic light")
expect_failure(sub_band_model_mono "[calibration]\nenabled = true\nsub_band_model = \"wavelengths\"\n"
               "sub_band_model_mono.toml:3: calibration.sub_band_model: expected \"centre\" unless enabled = true over a band")
expect_failure(jacobian_model_bench "[instrument]\nkind = \"files\"\noutbox = \"o\"\ninbox = \"i\"\n[control]\njacobian_model = \"truth\"\n"
               "jacobian_model_bench.toml:6: control.jacobian_model: expected \"ideal\" with \\[instrument\\] kind = \"files\"")
# Found only once the Jacobian exists: still no output folder (the cache may hold the Jacobian).
file(WRITE ${WORK}/too_many_modes.toml "[optics]\npupil_pixels = 64\n[detector]\npixels = 48\n[control]\nmodes = 100000\n")
execute_process(COMMAND ${PROGRAM} run ${WORK}/too_many_modes.toml --out ${WORK}/out_modes --no-cache
                RESULT_VARIABLE rc ERROR_VARIABLE stderr OUTPUT_QUIET)
if(NOT rc EQUAL 1 OR NOT stderr MATCHES "TruncatedSvd modes: expected at most the rank of the Jacobian" OR EXISTS ${WORK}/out_modes)
  message(FATAL_ERROR "too_many_modes: exit ${rc}, said\n${stderr}")
endif()
message(STATUS "too_many_modes: ${stderr}")
# The same FITS keys with maps of the right size are accepted (pupil, apodizer, Lyot stop, aberrations).
execute_process(COMMAND ${FITS_TOOL} write ${WORK}/ones_64.fits 64 64)
file(WRITE ${WORK}/fits_maps.toml "[optics]\npupil_pixels = 64\n[detector]\npixels = 48\n[pupil]\nkind = \"fits\"\nfile = \"ones_64.fits\"\n"
     "[apodizer]\nkind = \"fits\"\nfile = \"ones_64.fits\"\n[lyot_stop]\nfile = \"ones_64.fits\"\n"
     "[aberrations]\nkind = \"fits\"\nphase_file = \"ones_64.fits\"\n[control]\nmodes = 50\niterations = 1\n")
execute_process(COMMAND ${PROGRAM} run ${WORK}/fits_maps.toml --out ${WORK}/out_fits_maps --no-cache
                RESULT_VARIABLE rc OUTPUT_VARIABLE stdout ERROR_VARIABLE stderr)
if(NOT rc EQUAL 0 OR NOT EXISTS ${WORK}/out_fits_maps/summary.png)
  message(FATAL_ERROR "fits_maps: a configuration with FITS maps of the right size failed (${rc}):\n${stdout}\n${stderr}")
endif()
