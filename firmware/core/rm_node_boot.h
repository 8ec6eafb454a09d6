/*
 * rm_node_boot.h - the application's side of a chain update (docs/board.md, "Update
 * protocol"): BOOT_ENTER asks a node to restart into its chain bootloader.
 *
 * The node cannot restart the moment the message arrives: a broadcast BOOT_ENTER must
 * first leave it toward the tip, and the link must see it acknowledged, or the nodes
 * beyond would never hear it. So the handler only arms a countdown, and the board's main
 * loop asks rm_node_boot_due after every tick; the restart itself (boot mailbox, system
 * reset) is the board's.
 */
#ifndef RM_NODE_BOOT_H
#define RM_NODE_BOOT_H

#include <stdint.h>

#include "rm_node.h"

/* Longest wait before the restart, in ticks (0.5 s): a neighbour that does not take the
 * forwarded message in that time will not, and the host finds it by BOOT_QUERY. */
#define RM_NODE_BOOT_WAIT_TICKS 50u

/* BOOT_ENTER arrived (on_request, rm_node_route.c): arm the countdown. */
void node_on_boot_enter(rm_node_t *node);

/*
 * Call once per tick. 1 when the node should restart into its bootloader now: BOOT_ENTER
 * arrived at least two ticks ago and nothing is left to send (queue empty, no frame
 * unacknowledged on either port), or RM_NODE_BOOT_WAIT_TICKS passed. Else 0.
 */
int32_t rm_node_boot_due(rm_node_t *node);

#endif
