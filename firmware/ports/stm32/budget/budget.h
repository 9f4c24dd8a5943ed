/* budget.h - hook of the instruction-budget image: the core is built with -DPN_NAV_MARK(b)=pn_budget_mark(b). */
#ifndef PN_STM32_BUDGET_H
#define PN_STM32_BUDGET_H
void pn_budget_mark(int block);
#endif
