# check_deeper(SUMMARY CHECKER FACTOR CONTEXT [INITIAL_KEY FINAL_KEY]): fails unless the summary.json SUMMARY records a
# final mean normalised intensity at least FACTOR below its initial one (compared by CHECKER, the fits_tool: CMake has
# no floating-point arithmetic); the keys are JSON paths as lists (default initial_mean_normalized_intensity and
# final_mean_normalized_intensity); CONTEXT is printed with the failure.
function(check_deeper summary_file checker factor context)
  set(initial_key initial_mean_normalized_intensity)
  set(final_key final_mean_normalized_intensity)
  if(ARGC GREATER 5)
    set(initial_key ${ARGV4})
    set(final_key ${ARGV5})
  endif()
  file(READ ${summary_file} summary)
  string(JSON initial GET "${summary}" ${initial_key})
  string(JSON final GET "${summary}" ${final_key})
  execute_process(COMMAND ${checker} deeper ${initial} ${final} ${factor} RESULT_VARIABLE rc OUTPUT_VARIABLE deeper ERROR_VARIABLE deeper)
  if(NOT rc EQUAL 0)
    message(FATAL_ERROR "the dark hole did not dig: ${deeper}\n${context}")
  endif()
  message(STATUS "${deeper}")
endfunction()
