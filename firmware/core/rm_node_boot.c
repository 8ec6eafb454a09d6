/* rm_node_boot.c - BOOT_ENTER: restart into the chain bootloader once it has been passed
 * on (see rm_node_boot.h). */
#include "rm_node_boot.h"

#include "rm_link.h"

void node_on_boot_enter(rm_node_t *node)
{
    if (node->boot_wait == 0u) node->boot_wait = RM_NODE_BOOT_WAIT_TICKS;
}

int32_t rm_node_boot_due(rm_node_t *node)
{
    if (node->boot_wait == 0u) return 0;
    node->boot_wait--;
    if (node->boot_wait == 0u) return 1;
    /* two ticks at least: the forwarded copy is sent by the tick after the one that
     * received it at the latest */
    return node->boot_wait <= RM_NODE_BOOT_WAIT_TICKS - 2u && node->queue.count == 0u
           && rm_link_in_flight(&node->link[RM_PORT_BASE]) == 0u
           && rm_link_in_flight(&node->link[RM_PORT_TIP]) == 0u;
}
