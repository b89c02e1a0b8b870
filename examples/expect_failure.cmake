# Runs PROGRAM with ARGS and --out OUT and expects a clean error: exit code 1, a message on stderr matching REGEX,
# and no output folder.
file(REMOVE_RECURSE ${OUT})
execute_process(COMMAND ${PROGRAM} ${ARGS} --out ${OUT} RESULT_VARIABLE rc OUTPUT_VARIABLE out ERROR_VARIABLE err)
if(NOT rc EQUAL 1)
  message(FATAL_ERROR "${PROGRAM} ${ARGS} exited with ${rc}, not 1 (a clean error):\n${out}\n${err}")
endif()
if(NOT err MATCHES "${REGEX}")
  message(FATAL_ERROR "${PROGRAM} ${ARGS} said\n${err}\nexpected a message matching: ${REGEX}")
endif()
if(EXISTS ${OUT})
  message(FATAL_ERROR "${PROGRAM} ${ARGS} left ${OUT} behind")
endif()
message(STATUS "${err}")
