/* The DCP slave description (DCP 1.0 XML, dcpSlaveDescription) of a hosted FMU: its inputs,
 * outputs and parameters with their DCP types, units and start values, the operating modes,
 * time resolution and UDP/IPv4 endpoint of the target. */
#ifndef USV_TARGET_SLAVE_DESCRIPTION_H
#define USV_TARGET_SLAVE_DESCRIPTION_H

#include <stdint.h>

#include "fmu_model.h"

/* the resolution the description recommends: 1 ms */
#define TARGET_TIME_RES_NUMERATOR 1
#define TARGET_TIME_RES_DENOMINATOR 1000

/* the DCP type of an FMU variable's values in DAT and CFG_parameter PDUs */
uint8_t dcp_type_of(const fmu_var *v);

/* the slave's UUID (text, 36 characters) and its 16 bytes as STC_register carries them:
 * the FMU's token where it is a UUID, else one derived from it */
void slave_uuid(const fmu_model *m, char text[37], uint8_t bytes[16]);

/* Write the description to `path`; 0, or -1 with errno set. */
int slave_description_write(const char *path, const fmu_model *m, const char *host, uint16_t port);

#endif
