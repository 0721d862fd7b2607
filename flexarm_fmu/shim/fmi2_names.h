/* fmi2_names.h - the FMI 2.0 names under which shim_api.h (the in-process shims) and proxy_state.h (the
 * portable FMUs' proxies) write their FMU state functions once for both FMI versions: status type and values,
 * types, the state functions. Included after fmi2Functions.h. */
#ifndef FLEXARM_FMI2_NAMES_H
#define FLEXARM_FMI2_NAMES_H

#define ST fmi2Status
#define ST_OK fmi2OK
#define ST_WARNING fmi2Warning
#define ST_ERROR fmi2Error
#define ST_FATAL fmi2Fatal
#define EXPORT FMI2_Export
#define INSTANCE fmi2Component
#define STATE fmi2FMUstate
#define BYTE fmi2Byte
#define GET_STATE fmi2GetFMUstate
#define SET_STATE fmi2SetFMUstate
#define FREE_STATE fmi2FreeFMUstate
#define STATE_SIZE fmi2SerializedFMUstateSize
#define SERIALIZE_STATE fmi2SerializeFMUstate
#define DESERIALIZE_STATE fmi2DeSerializeFMUstate

#endif
