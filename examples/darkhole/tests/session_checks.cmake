# Checks shared by the scripts that run a bench session behind files (run_bench_pair.cmake, capability_matrix.cmake,
# file_bench_simulator/run_pair.cmake).

# check_same_records(THROUGH_FILES IN_PROCESS FITS_TOOL TOLERANCE CONTEXT): the two summary.json texts record as many
# iterations, each measured mean within TOLERANCE of the other (relative; compared by FITS_TOOL, the fits_tool: CMake
# has no floating-point arithmetic); CONTEXT is printed with a failure.
function(check_same_records through_files in_process fits_tool tolerance context)
  string(JSON iterations LENGTH "${through_files}" iterations)
  string(JSON in_process_iterations LENGTH "${in_process}" iterations)
  if(NOT iterations EQUAL in_process_iterations)
    message(FATAL_ERROR "${iterations} records through files, ${in_process_iterations} in process\n${context}")
  endif()
  math(EXPR last "${iterations} - 1")
  foreach(i RANGE ${last})
    string(JSON a GET "${through_files}" iterations ${i} measured_mean_normalized_intensity)
    string(JSON b GET "${in_process}" iterations ${i} measured_mean_normalized_intensity)
    execute_process(COMMAND ${fits_tool} same ${a} ${b} ${tolerance} RESULT_VARIABLE rc OUTPUT_VARIABLE said ERROR_VARIABLE said)
    if(NOT rc EQUAL 0)
      message(FATAL_ERROR "iteration ${i}: ${a} through files, ${b} in process: ${said}\n${context}")
    endif()
  endforeach()
  message(STATUS "through files and in process alike over ${iterations} records")
endfunction()

# check_inbox_empty(INBOX): the run read every image the bench wrote.
function(check_inbox_empty inbox)
  file(GLOB left ${inbox}/*)
  if(left)
    message(FATAL_ERROR "images left in the inbox: ${left}")
  endif()
endfunction()
