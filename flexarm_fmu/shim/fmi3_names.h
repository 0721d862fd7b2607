/* fmi3_names.h - the FMI 3.0 names under which shim_api.h (the in-process shims) and proxy_state.h (the
 * portable FMUs' proxies) write their FMU state functions once for both FMI versions: status type and values,
 * types, the state functions. Included after fmi3Functions.h. */
#ifndef FLEXARM_FMI3_NAMES_H
#define FLEXARM_FMI3_NAMES_H

#define ST fmi3Status
#define ST_OK fmi3OK
#define ST_WARNING fmi3Warning
#define ST_ERROR fmi3Error
#define ST_FATAL fmi3Fatal
#define EXPORT FMI3_Export
#define INSTANCE fmi3Instance
#define STATE fmi3FMUState
#define BYTE fmi3Byte
#define GET_STATE fmi3GetFMUState
#define SET_STATE fmi3SetFMUState
#define FREE_STATE fmi3FreeFMUState
#define STATE_SIZE fmi3SerializedFMUStateSize
#define SERIALIZE_STATE fmi3SerializeFMUState
#define DESERIALIZE_STATE fmi3DeserializeFMUState

#endif
