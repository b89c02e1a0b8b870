# check_deeper(SUMMARY CHECKER FACTOR CONTEXT): fails unless the summary.json SUMMARY records a final mean normalised
# intensity at least FACTOR below its initial one (compared by CHECKER, the fits_tool: CMake has no floating-point
# arithmetic); CONTEXT is printed with the failure.
function(check_deeper summary_file checker factor context)
  file(READ ${summary_file} summary)
  string(JSON initial GET "${summary}" initial_mean_normalized_intensity)
  string(JSON final GET "${summary}" final_mean_normalized_intensity)
  execute_process(COMMAND ${checker} deeper ${initial} ${final} ${factor} RESULT_VARIABLE rc OUTPUT_VARIABLE deeper ERROR_VARIABLE deeper)
  if(NOT rc EQUAL 0)
    message(FATAL_ERROR "the dark hole did not dig: ${deeper}\n${context}")
  endif()
  message(STATUS "${deeper}")
endfunction()
