/*
 * sitl_decks.c: no deck is attached. The deck drivers talk to deck hardware
 * (I2C, SPI, UART, GPIO) and are not built (sitl-config); a board whose
 * drivers find no deck reports each driver's deck.bcXxx parameter as 0, and
 * clients read that group unguarded (cfclient's flight tab: bcFlow, bcFlow2,
 * bcLighthouse4, bcLoco, bcDWM1000). These are the 18 of a default build, in
 * its TOC order and with its types (the same list as sim/board.py, which a
 * test compares with this firmware's TOC).
 */
#include <stdint.h>

#include "param.h"

static const uint8_t absent = 0;

PARAM_GROUP_START(deck)
PARAM_ADD_CORE(PARAM_UINT8 | PARAM_RONLY, bcActiveMarker, &absent)
PARAM_ADD_CORE(PARAM_UINT8 | PARAM_RONLY, bcAI, &absent)
PARAM_ADD_CORE(PARAM_UINT8 | PARAM_RONLY, bcBuzzer, &absent)
PARAM_ADD_CORE(PARAM_UINT8 | PARAM_RONLY, bcFlow, &absent)
PARAM_ADD_CORE(PARAM_UINT8 | PARAM_RONLY, bcFlow2, &absent)
PARAM_ADD_CORE(PARAM_UINT8 | PARAM_RONLY, bcLedRing, &absent)
PARAM_ADD_CORE(PARAM_UINT8 | PARAM_RONLY, bcLighthouse4, &absent)
PARAM_ADD_CORE(PARAM_UINT8 | PARAM_RONLY, bcDWM1000, &absent)
PARAM_ADD_CORE(PARAM_UINT8 | PARAM_RONLY, bcLoco, &absent)
PARAM_ADD_CORE(PARAM_UINT8 | PARAM_RONLY, bcMultiranger, &absent)
PARAM_ADD(PARAM_UINT8 | PARAM_RONLY, bcOA, &absent)
PARAM_ADD_CORE(PARAM_UINT8 | PARAM_RONLY, bcUSD, &absent)
PARAM_ADD_CORE(PARAM_UINT8 | PARAM_RONLY, bcZRanger, &absent)
PARAM_ADD_CORE(PARAM_UINT8 | PARAM_RONLY, bcZRanger2, &absent)
PARAM_ADD_CORE(PARAM_UINT8 | PARAM_RONLY, bcColorLedBot, &absent)
PARAM_ADD_CORE(PARAM_UINT8 | PARAM_RONLY, bcColorLedTop, &absent)
PARAM_ADD_CORE(PARAM_UINT8 | PARAM_RONLY, bcCam, &absent)
PARAM_ADD(PARAM_UINT8 | PARAM_RONLY, bcCamLink, &absent)
PARAM_GROUP_STOP(deck)
