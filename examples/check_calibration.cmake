# check_against_truth(SUMMARY_TEXT MAP BOUND CONTEXT): fails unless the summary.json text SUMMARY_TEXT records the
# calibrated MAP (phase or log_amplitude) wrong by less than BOUND of the true map's rms, in the band the detector
# sees (calibration.against_truth, written by a simulated run); CONTEXT is printed with the failure.
function(check_against_truth summary map bound context)
  string(JSON error GET "${summary}" calibration against_truth ${map}_relative_error)
  message(STATUS "calibrated ${map} against the truth, in the band the detector sees: ${error} of its rms (below ${bound})")
  if(NOT error LESS bound)
    message(FATAL_ERROR "calibrated ${map}: error ${error} of the true map's rms, expected below ${bound}\n${context}")
  endif()
endfunction()
